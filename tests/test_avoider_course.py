"""Conflict detection in front of the learned policy (`sim_vehicles.avoider.course`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicles.avoider import Neighbour, Observation
from sim_vehicles.avoider.course import ActionCourse, ClearCourse
from sim_vehicles.avoider.drl import GA3C_WEIGHTS, DrlPolicy, load_policy
from sim_vehicles.avoider.inference import ACTIONS
from sim_vehicles.avoider.safety import time_to_conflict

RADIUS, SPEED = 0.5, 1.0


def observation(neighbours=(), waypoint=(10.0, 0.0), rects=np.zeros((0, 4)), final=True, dt=0.05) -> Observation:
    return Observation(np.zeros(2), np.zeros(2), RADIUS, SPEED, 0.0, np.array(waypoint, dtype=float), final, dt,
                       tuple(neighbours), rects)


def test_a_clear_course_is_flown_straight_at_the_preferred_speed():
    course = ClearCourse()
    aside = Neighbour(np.array([4.0, 5.0]), np.zeros(2), 0.5, "vehicle")
    command = course.command(observation([aside]), np.array([10.0, 0.0]))
    assert (command.speed, command.heading) == (SPEED, 0.0)
    slow_near_goal = course.command(observation(waypoint=(0.02, 0.0)), np.array([0.02, 0.0]))
    assert slow_near_goal.speed == pytest.approx(0.02 / 0.05)  # no overshoot in the last step


def test_a_parked_vehicle_in_the_way_is_passed_by_the_smallest_left_turn_that_clears_it():
    course = ClearCourse()
    parked = Neighbour(np.array([1.5, 0.0]), np.zeros(2), 0.5, "vehicle")
    command = course.command(observation([parked]), np.array([10.0, 0.0]))
    assert command.heading > 0  # left first
    velocity = SPEED * np.array([math.cos(command.heading), math.sin(command.heading)])
    reach = RADIUS + 0.5 + 0.1 * course.margin
    assert math.isinf(time_to_conflict(parked.position[None], -velocity[None], reach)[0])  # it clears the parked one
    smaller = command.heading - math.radians(15)
    v_smaller = SPEED * np.array([math.cos(smaller), math.sin(smaller)])
    assert time_to_conflict(parked.position[None], -v_smaller[None], reach)[0] <= course.horizon  # and no smaller turn does


def test_a_mover_on_a_collision_course_is_left_to_the_policy():
    head_on = Neighbour(np.array([3.0, 0.0]), np.array([-1.0, 0.0]), 0.5, "vehicle")
    assert ClearCourse().command(observation([head_on]), np.array([10.0, 0.0])) is None
    policy = DrlPolicy(load_policy(GA3C_WEIGHTS), course=ClearCourse())  # GA3C-CADRL's regime: decides every 0.1 s
    policy.decide(observation([head_on]))
    assert (policy.drawn, policy.decisions) == (1, 1)  # the policy drew the action
    policy.decide(observation(waypoint=(10.0, 3.0)))
    assert (policy.drawn, policy.decisions) == (1, 1)  # held for the decision period (0.1 s, two 0.05 s steps)
    command = policy.decide(observation(waypoint=(10.0, 3.0)))
    assert (policy.drawn, policy.decisions) == (1, 2)  # nothing in the way: the course decided
    assert (command.speed, command.heading) == (SPEED, pytest.approx(math.atan2(3.0, 10.0)))


def test_a_wall_ahead_turns_it_and_a_goal_reached_first_does_not():
    course = ClearCourse()
    wall = np.array([[1.0, -5.0, 2.0, 0.2]])  # its top edge 0.2 m left of the line: flying straight enters it
    turned = course.command(observation(rects=wall), np.array([10.0, 0.0]))
    assert turned.heading > math.radians(30)
    # a parked vehicle beyond the final waypoint does not count: the vehicle stops first
    beyond = Neighbour(np.array([2.5, 0.0]), np.zeros(2), 0.5, "vehicle")
    assert course.command(observation([beyond], waypoint=(1.0, 0.0)), np.array([1.0, 0.0])).heading == 0.0


def test_the_course_to_a_detours_corner_is_looked_at_no_farther_than_the_corner():
    # a vehicle parked 1.5 m beyond the corner: flown on past it, the course would meet it; but the vehicle
    # turns at the corner, so the course is clear
    parked = Neighbour(np.array([5.5, 0.0]), np.zeros(2), RADIUS)
    obs = Observation(np.zeros(2), np.zeros(2), RADIUS, 3.0, 0.0, np.array([10.0, 10.0]), True, 0.05, (parked,))
    course, corner = ClearCourse(turn_round_static=False), np.array([4.0, 0.0])
    assert course.resolve(obs, corner) == (None, True)
    command, conflict = course.resolve(obs, corner, turn_at_target=True)
    assert not conflict and command.heading == pytest.approx(0.0) and command.speed == pytest.approx(3.0)


def test_the_geometric_course_turns_round_a_mover_too():
    # distill's geometric teacher: the smallest left turn clear of the mover for the horizon, at the preferred speed
    head_on = Neighbour(np.array([3.0, 0.0]), np.array([-1.0, 0.0]), 0.5, "vehicle")
    geometric = ClearCourse(turn_round_movers=True)
    command, conflict = geometric.resolve(observation([head_on]), np.array([10.0, 0.0]))
    assert conflict and command.heading > 0 and command.speed == SPEED
    reach = RADIUS + 0.5 + geometric.margin
    clears = lambda heading: time_to_conflict(head_on.position[None], (head_on.velocity - SPEED * np.array(  # noqa: E731
        [math.cos(heading), math.sin(heading)]))[None], reach)[0] > geometric.horizon
    assert clears(command.heading) and not clears(command.heading - math.radians(15))
    # and with the policy's course (the UAV regime's: nothing turned round) the same encounter is the policy's
    assert ClearCourse(turn_round_static=False).resolve(observation([head_on]), np.array([10.0, 0.0])) == (None, True)


def test_the_action_course_resolves_a_conflict_with_the_clear_action_that_makes_the_most_progress():
    # distill's action teacher: one of the policy's own actions from the current heading, clear for the horizon
    head_on = Neighbour(np.array([4.5, 0.0]), np.array([-1.0, 0.0]), 0.5, "vehicle")
    teacher = ActionCourse()
    obs = observation([head_on])
    command, conflict = teacher.resolve(obs, np.array([10.0, 0.0]))
    assert conflict
    taken = [(f, t) for f, t in ACTIONS if math.isclose(command.speed, f * SPEED) and math.isclose(command.heading, obs.heading + t)]
    assert len(taken) == 1  # exactly an action of the network's, no rounding
    reach = RADIUS + 0.5 + teacher.margin
    def clears(fraction: float, turn: float) -> bool:
        velocity = fraction * SPEED * np.array([math.cos(turn), math.sin(turn)])
        return time_to_conflict(head_on.position[None], (head_on.velocity - velocity)[None], reach)[0] > teacher.horizon
    assert clears(*taken[0])
    progress = lambda action: action[0] * math.cos(action[1])  # noqa: E731
    assert all(progress(a) <= progress(taken[0]) + 1e-12 for a in ACTIONS if a[0] > 0 and clears(*a))
    assert taken[0][1] > 0  # of mirror-image actions the left one
    # no moving action clears a closer one: the policy decides
    closer = Neighbour(np.array([3.5, 0.0]), np.array([-1.0, 0.0]), 0.5, "vehicle")
    assert teacher.resolve(observation([closer]), np.array([10.0, 0.0])) == (None, True)
    # a clear course is flown straight, as the policy's course flies it
    assert teacher.resolve(observation(), np.array([10.0, 0.0])) == ClearCourse(turn_round_static=False).resolve(observation(), np.array([10.0, 0.0]))


def test_a_near_miss_with_a_mover_is_eased_off_by_a_small_turn_and_an_encounter_is_not():
    """The UAV regime's course (``nudge``): a mover that would pass just inside the margin is cleared by the
    smallest small turn that does it, here 6 degrees away from it (3 are not enough, and turning towards
    it is worse); a head-on mover needs more than a small turn, so the policy still resolves it."""
    course = ClearCourse(turn_round_static=False, nudge=True)
    near_miss = Neighbour(np.array([3.0, 1.1]), np.array([-1.0, 0.0]), 0.5, "vehicle")  # 1.1 m aside, inside 1.0 + 0.2
    command, conflict = course.resolve(observation([near_miss]), np.array([10.0, 0.0]))
    assert conflict and command is not None
    assert (command.speed, command.heading) == (SPEED, pytest.approx(math.radians(-6)))
    reach = RADIUS + 0.5 + course.margin
    for turn, clear in ((-6, True), (-3, False)):
        heading = math.radians(turn)
        velocity = SPEED * np.array([math.cos(heading), math.sin(heading)])
        assert math.isinf(time_to_conflict(near_miss.position[None], (near_miss.velocity - velocity)[None], reach)[0]) == clear
    assert ClearCourse(turn_round_static=False).resolve(observation([near_miss]), np.array([10.0, 0.0])) == (None, True)
    head_on = Neighbour(np.array([3.0, 0.0]), np.array([-1.0, 0.0]), 0.5, "vehicle")
    assert course.resolve(observation([head_on]), np.array([10.0, 0.0])) == (None, True)
