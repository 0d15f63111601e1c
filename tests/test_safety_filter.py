"""The safety filter's geometry and decisions, without processes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.geometry import rectangle_distance
from sim_vehicles.avoider import Command, Neighbour, Observation, SafetyFilter, StraightAvoider
from sim_vehicles.avoider.safety import HEADING_FIRST, PROGRESS_FIRST, ConflictGeometry, first_rect_entry, time_to_conflict


def test_time_to_conflict_solves_the_closing_quadratic():
    t = time_to_conflict(np.array([[10.0, 0.0], [10.0, 5.0], [0.5, 0.0]]), np.array([[-2.0, 0.0], [-2.0, 0.0], [1.0, 0.0]]), 1.0)
    assert t[0] == pytest.approx(4.5)  # 10 m closing at 2 m/s, contact at 1 m
    assert math.isinf(t[1])  # passes 5 m abeam
    assert t[2] == 0.0  # already inside


def observation(neighbours, heading_to=(10.0, 0.0), final=False):
    return Observation(np.zeros(2), np.zeros(2), 0.6, 5.0, 0.0, np.array(heading_to), final, 0.05, tuple(neighbours))


def test_a_clear_path_is_left_alone_and_a_head_on_one_is_overridden():
    f = SafetyFilter(StraightAvoider())
    clear = f.decide(observation([Neighbour(np.array([5.0, 6.0]), np.zeros(2), 0.6)]))
    assert (clear.speed, clear.heading) == (5.0, 0.0)
    head_on = Neighbour(np.array([6.0, 0.0]), np.array([-5.0, 0.0]), 0.6, "obstacle")
    dodge = f.decide(observation([head_on]))
    assert dodge.heading != 0.0
    velocity = np.array([[dodge.speed * math.cos(dodge.heading), dodge.speed * math.sin(dodge.heading)]])
    assert time_to_conflict(head_on.position[None], head_on.velocity - velocity, 1.2 + f.margin)[0] > f.horizon  # safe for the horizon
    assert f.overrides == 1 and f.override_rate == 0.5


def test_static_boundaries_at_exactly_the_planned_clearance_do_not_trigger_it():
    f = SafetyFilter(StraightAvoider())
    wall = Neighbour(np.array([3.0, 0.6]), np.zeros(2), 0.0, "static")  # flying along a wall 0.6 m away
    command = f.decide(observation([wall]))
    assert (command.speed, command.heading) == (5.0, 0.0) and f.overrides == 0


def test_inside_the_margin_it_steers_out_instead_of_holding_course():
    f = SafetyFilter(StraightAvoider())
    # a vehicle crossing just ahead, already within the 0.3 m margin (gap 0.1 m), coming our way
    crossing = Neighbour(np.array([1.3, 0.0]), np.array([0.0, 0.0]) + np.array([-0.5, 0.0]), 0.6)
    command = f.decide(observation([crossing]))
    velocity = np.array([command.speed * math.cos(command.heading), command.speed * math.sin(command.heading)])
    closing_rate = np.dot(crossing.position, crossing.velocity - velocity)
    assert closing_rate >= 0.0, "the chosen command must not close the distance"


def test_a_goal_beside_a_stopped_vehicle_stays_reachable():
    # the goal lies 0.1 m outside the combined radius of a vehicle that has stopped there (closer than the mover margin)
    stopped = Neighbour(np.array([3.0, 1.4]), np.zeros(2), 0.6)
    f = SafetyFilter(StraightAvoider())
    command = f.decide(observation([stopped], heading_to=(3.0, 0.1), final=True))
    assert f.overrides == 0 and command.speed > 0


def test_conflict_times_for_many_candidates_match_the_plain_quadratic():
    # the geometry expands |p + (u - w) t| into per-neighbour terms and one matrix product; every
    # pair must still give what time_to_conflict gives for it alone, inside neighbours included
    rng = np.random.default_rng(7)
    kinds = ["vehicle", "vehicle", "static", "vehicle", "obstacle", "static"]
    neighbours = [Neighbour(rng.uniform(-2, 2, 2), np.zeros(2) if k == "static" or i == 3 else rng.uniform(-1, 1, 2),
                            0.0 if k == "static" else 0.4, k) for i, k in enumerate(kinds)]
    neighbours.append(Neighbour(np.array([0.9, 0.0]), np.array([-0.3, 0.0]), 0.4))  # inside the margin, closing
    obs = observation(neighbours)
    geometry = ConflictGeometry.of(obs, 0.1)
    velocities = rng.uniform(-1.5, 1.5, (40, 2))
    times = geometry.conflict_times(velocities)
    assert times.shape == (40, len(neighbours)) and geometry.inside.any()
    np.testing.assert_array_equal(geometry.first_conflict(velocities), times.min(axis=1))  # the fused kernel of the filter
    for j, n in enumerate(neighbours):
        rel_v = n.velocity - velocities
        if geometry.inside[j]:
            closing = (n.position * rel_v).sum(axis=1) < 0
            expected = np.where(closing, 0.0, time_to_conflict(np.broadcast_to(n.position, rel_v.shape), rel_v, geometry.hard[j]))
        else:
            expected = time_to_conflict(np.broadcast_to(n.position, rel_v.shape), rel_v, geometry.reach[j])
        np.testing.assert_allclose(times[:, j], expected, rtol=1e-9, atol=1e-12)


class HalfSpeedAhead:
    """An inner avoider that flies straight on at half the vehicle's speed."""

    name = "half"

    def decide(self, obs: Observation) -> Command:
        return Command(0.5 * obs.max_speed, 0.0)


def test_a_vehicle_that_slowed_down_may_speed_up_to_get_out_of_a_movers_way():
    # a 1.6 m/s mover 0.2 m behind a 2.6 m/s UAV that flies on at 1.3 m/s: at half speed or less every way
    # is caught within the look, at full speed straight on it gets away
    mover = Neighbour(np.array([-1.4, 0.0]), np.array([1.6, 0.0]), 0.6, "obstacle")
    obs = Observation(np.zeros(2), np.array([1.3, 0.0]), 0.6, 2.6, 0.0, np.array([30.0, 0.0]), False, 0.05, (mover,))
    f = SafetyFilter(HalfSpeedAhead(), dodge=True)
    command = f.decide(obs)
    assert f.overrides == 1 and command.speed > 1.3
    velocity = np.array([[command.speed * math.cos(command.heading), command.speed * math.sin(command.heading)]])
    escape = 2 * f.horizon_for(obs)
    assert time_to_conflict(mover.position[None], mover.velocity - velocity, 1.2 + f.margin)[0] > escape


def test_a_rectangle_check_samples_the_next_control_step_whatever_the_horizon():
    # a UAV passing a block's corner at 5 m/s comes within its radius only around its next step, t = dt
    # (the default step, the 20 Hz control period); a horizon of 0.07 s is no whole number of steps, and
    # samples spread evenly over it missed that step
    rect, radius, dt = np.array([[0.0, 0.0, 1.0, 1.0]]), 0.5, 0.05
    velocity = 5.0 * np.array([1.0, -1.0]) / math.sqrt(2)
    closest = np.array([1.0, 1.0]) + 0.49 * np.array([1.0, 1.0]) / math.sqrt(2)  # 0.49 m from the corner at t = dt
    position = closest - velocity * dt
    assert first_rect_entry(position, radius, rect, velocity[None], 0.07)[0] == pytest.approx(dt)
    wide = closest + 0.02 * np.array([1.0, 1.0]) / math.sqrt(2) - velocity * dt  # 0.51 m: clear
    assert math.isinf(first_rect_entry(wide, radius, rect, velocity[None], 0.07)[0])


class Wants:
    """An inner avoider that always asks for the same command."""

    name = "wants"

    def __init__(self, command: Command) -> None:
        self.command = command

    def decide(self, obs: Observation) -> Command:
        return self.command


def step_of(command: Command, dt: float = 0.05) -> np.ndarray:
    return dt * command.speed * np.array([math.cos(command.heading), math.sin(command.heading)])


def test_a_vehicle_squeezed_against_a_block_takes_the_passing_vehicles_margin_not_the_block():
    # a 1.14 m/s UAV 5 mm below a block's edge, a 2.34 m/s UAV passing it within the 0.1 m margin (gap 0.055 m):
    # every candidate conflicts with the passing one at once, so the filter must choose by what it would touch;
    # by the margin's conflict alone it took its wanted heading into the block
    block = np.array([[-5.0, 0.605, 5.0, 5.0]])
    passing = Neighbour(np.array([0.67, -1.06]), np.array([-2.34, 0.0]), 0.6)
    wanted = Command(1.14, math.radians(150))
    obs = Observation(np.zeros(2), np.zeros(2), 0.6, 1.14, wanted.heading, np.array([-5.0, 3.0]), False, 0.05, (passing,), block)
    f = SafetyFilter(Wants(wanted), dodge=True)
    command = f.decide(obs)
    after = step_of(command)
    assert f.overrides == 1
    assert rectangle_distance(after[None], block).min() >= 0.6
    assert math.hypot(*(passing.position + 0.05 * passing.velocity - after)) > 1.2


def test_a_vehicle_just_ahead_may_stop_dead_and_is_not_flown_into():
    # a 5 m/s UAV 0.15 m behind another flying on at 5 m/s: at constant velocity they never meet, but the one
    # ahead may stop at its goal this step, and a full-speed step (0.25 m) would then reach it
    ahead = Neighbour(np.array([1.35, 0.0]), np.array([5.0, 0.0]), 0.6)
    f = SafetyFilter(StraightAvoider())
    command = f.decide(observation([ahead], heading_to=(30.0, 0.0)))
    assert f.overrides == 1
    assert math.hypot(*(ahead.position - step_of(command))) >= 1.2
    farther = Neighbour(np.array([3.0, 0.0]), np.array([5.0, 0.0]), 0.6)  # a step cannot reach it: left alone
    command = f.decide(observation([farther], heading_to=(30.0, 0.0)))
    assert f.overrides == 1 and (command.speed, command.heading) == (5.0, 0.0)


def test_a_neighbour_that_may_turn_towards_the_next_step_is_given_room():
    # two 5 m/s UAVs that had just dodged each other, 0.32 m apart: the host wants its goal back (-13.5 deg),
    # which is clear of the other's constant-velocity course (-85.5 deg) by the margin, but the other turns
    # back to its own goal (-147 deg) at the same step, and had the host flown on they would have touched
    def polar(speed, degrees):
        return speed * np.array([math.cos(math.radians(degrees)), math.sin(math.radians(degrees))])

    other = Neighbour(np.array([1.337, -0.731]), polar(5.0, -85.5), 0.6)
    wanted = Command(5.0, math.radians(-13.5))
    obs = Observation(np.zeros(2), polar(5.0, 47.6), 0.6, 5.0, math.radians(47.6), np.array([25.0, -6.0]), False, 0.05, (other,))
    f = SafetyFilter(Wants(wanted), dodge=True)
    assert math.hypot(*(other.position + 0.05 * other.velocity - step_of(wanted))) > 1.2  # clear at constant velocity
    assert math.hypot(*(other.position + 0.05 * polar(5.0, -147.0) - step_of(wanted))) < 1.2  # not if it turns back
    command = f.decide(obs)
    assert f.overrides == 1
    assert math.hypot(*(other.position - step_of(command))) >= 1.2 + 0.05 * 5.0  # out of all it can reach in a step
    far = Neighbour(np.array([2.5, -1.4]), other.velocity, 0.6)  # a step cannot bring it near: left alone
    command = f.decide(Observation(obs.position, obs.velocity, 0.6, 5.0, obs.heading, obs.waypoint, False, 0.05, (far,)))
    assert f.overrides == 1 and (command.speed, command.heading) == (wanted.speed, wanted.heading)


def test_when_nothing_at_the_wanted_speed_stays_clear_the_full_speed_is_looked_at_too():
    # a UAV flying 1 m/s of its 4 in a pocket of blocks open to the west, a 4 m/s mover coming in behind it:
    # every command at up to the wanted 1 m/s is caught within the horizon, and no command at any speed stays
    # clear for twice the horizon (the blocks), but at 4 m/s eastwards the vehicle stays clear for the horizon
    pocket = np.array([[-10.0, 1.8, 10.0, 10.0], [-10.0, -10.0, 10.0, -1.8], [3.4, -1.8, 10.0, 1.8]])
    mover = Neighbour(np.array([-2.2, 0.0]), np.array([4.0, 0.0]), 0.6)
    wanted = Command(1.0, 0.0)
    obs = Observation(np.zeros(2), np.array([1.0, 0.0]), 0.6, 4.0, 0.0, np.array([20.0, 0.0]), False, 0.05, (mover,), pocket)
    f = SafetyFilter(Wants(wanted), dodge=True)
    command = f.decide(obs)
    assert f.overrides == 1 and command.speed > wanted.speed
    velocity = command.speed * np.array([math.cos(command.heading), math.sin(command.heading)])
    t = np.linspace(0.0, f.horizon_for(obs), 51)[:, None]
    assert (np.hypot(*(mover.position + mover.velocity * t - velocity * t).T) > 1.2).all()
    assert (rectangle_distance(velocity * t, pocket) >= 0.6).all()


def test_a_faster_mover_closing_in_beside_a_block_is_looked_at_until_its_whole_way_can_be_crossed():
    # a 1.51 m/s UAV along a block's south side (0.39 m from it), a 2.69 m/s mover 2.65 m behind on a line rising
    # into its own (a validation case): flown on, they conflict in 1.27 s, later than the 0.78 s the vehicle needs
    # to step its own width aside, but that step north is closed by the block, and crossing the mover's way takes
    # 1.5 s. A block farther off, or a mover it outruns, leaves the look as it was
    block = np.array([[-6.0, 0.93, 2.5, 10.0]])

    def decide(rects: np.ndarray, mover_speed: float) -> tuple[SafetyFilter, Observation, Command]:
        mover = Neighbour(np.array([-2.6, -0.5]), mover_speed * np.array([0.98, 0.198]), 0.54, "obstacle")
        obs = Observation(np.zeros(2), np.array([1.51, 0.0]), 0.54, 1.51, 0.0, np.array([40.0, 0.0]), False, 0.05, (mover,), rects)
        f = SafetyFilter(Wants(Command(1.51, 0.0)), dodge=True)
        return f, obs, f.decide(obs)

    f, obs, command = decide(block, 2.69)
    assert f.horizon_for(obs) == pytest.approx((2 * 1.08 + f.margin) / 1.51)
    assert f.overrides == 1 and command.heading < 0  # away from the block, across the mover's line
    velocity = command.speed * np.array([math.cos(command.heading), math.sin(command.heading)])
    mover = obs.neighbours[0]
    assert time_to_conflict(mover.position, mover.velocity - velocity, 1.08 + f.margin)[0] > 2 * f.horizon_for(obs)
    for rects, speed in [(block + [0, 0.4, 0, 0], 2.69), (block, 1.4)]:
        f, obs, command = decide(rects, speed)
        assert f.horizon_for(obs) == pytest.approx((2 * 0.54 + f.margin) / 1.51)
        assert f.overrides == 0 and (command.speed, command.heading) == (1.51, 0.0)


def closest_gap(command: Command, other: Neighbour, host_radius: float, seconds: float) -> float:
    """The smallest gap between the host flying `command` from the origin and `other` at its velocity, over `seconds`."""
    times = np.linspace(0.0, seconds, 200)[:, None]
    host = times * (command.speed * np.array([math.cos(command.heading), math.sin(command.heading)]))
    return float(np.hypot(*(other.position + times * other.velocity - host).T).min() - host_radius - other.radius)


def test_a_vehicle_near_its_goal_that_must_flee_a_mover_looks_its_whole_way_not_to_its_goal():
    # a 1 m/s UAV 0.46 m from its final waypoint, a 1.74 m/s mover closing from the north-west on a line through
    # that waypoint: checked only until the wanted command's arrival (0.46 s), every step took the smallest turn
    # clear for that long, along the mover's line, until it was caught
    mover = Neighbour(np.array([0.441, 1.551]), np.array([-0.866, -1.504]), 0.6)
    wanted = Command(1.0, -0.647)
    obs = Observation(np.zeros(2), np.array([0.389, -0.921]), 0.6, 1.0, -1.171, np.array([0.438, 0.132]), True, 0.05, (mover,))
    f = SafetyFilter(Wants(wanted), dodge=True)
    command = f.decide(obs)
    assert f.overrides == 1
    look = f.horizon_for(obs)
    assert closest_gap(command, mover, 0.6, 2 * look) > 0.0


def test_two_vehicles_at_rest_side_by_side_do_not_both_set_off_into_each_other():
    # two 5 m/s UAVs 0.25 m apart, both at rest: each sees the other standing still and its own course passing
    # it, and both set off in the same control step; at rest, the other may set off at the host's speed
    other = Neighbour(np.array([0.4623, 1.3789]), np.zeros(2), 0.6)
    goal = np.array([-6.348, 8.8164])
    wanted = Command(5.0, math.atan2(goal[1], goal[0]) + math.radians(3))
    at_rest = Observation(np.zeros(2), np.zeros(2), 0.6, 5.0, wanted.heading, goal, True, 0.05, (other,))
    f = SafetyFilter(Wants(wanted), dodge=True)
    command = f.decide(at_rest)
    assert f.overrides == 1
    other_goal = np.array([-3.72, -3.4])  # where the other would set off to, at 5 m/s
    other_step = other.position + 0.05 * 5.0 * other_goal / np.hypot(*other_goal)
    assert math.hypot(*(other_step - step_of(command))) > 1.2
    # moving, the host keeps only the stopped vehicle's tenth of the margin: it may have arrived, and parks
    flying = Observation(np.zeros(2), step_of(wanted) / 0.05, 0.6, 5.0, wanted.heading, goal, True, 0.05, (other,))
    moving_filter = SafetyFilter(Wants(wanted), dodge=True)
    assert moving_filter.decide(flying) == wanted and moving_filter.overrides == 0


def test_beside_a_block_a_faster_mover_closing_in_is_got_out_of_at_speed_not_slowly():
    # a 1.5 m/s UAV flying north 0.69 m east of a block's east wall, a 2.68 m/s mover coming through the block
    # from the west on a line 1 m south of it (a validation case): the smallest change clear for the escape look
    # was a quarter of its speed on its heading, which left it in the mover's way with 0.23 m to spare, until a
    # third vehicle closed the way north and the mover caught it. Beside a block, a faster mover is got out of at speed
    block = np.array([[-7.3291, -4.9322, -1.2941, 4.4953]])
    mover = Neighbour(np.array([-5.0858, 0.814]), np.array([2.6776, -0.9825]), 0.6)
    other = Neighbour(np.array([-1.3655, 5.1417]), np.array([2.0095, -0.4518]), 0.6)
    wall = Neighbour(np.array([-1.2941, 0.0]), np.zeros(2), 0.0, "static")
    wanted = Command(1.5, 1.942)
    obs = Observation(np.zeros(2), np.array([-0.5442, 1.398]), 0.6, 1.5, 1.942, np.array([-31.79, 13.65]), True, 0.05,
                      (other, mover, wall), block)
    f = SafetyFilter(Wants(wanted), dodge=True)
    command = f.decide(obs)
    assert f.overrides == 1 and command.speed == pytest.approx(1.5)
    escape = 2 * f.horizon_for(obs)
    assert closest_gap(command, mover, 0.6, escape) > f.margin
    times = np.linspace(0.0, escape, 100)[:, None]
    assert (rectangle_distance(times * step_of(command) / 0.05, block) >= 0.6).all()


def test_in_the_uav_regime_a_replacement_keeps_the_most_progress_not_the_heading():
    """A 1 m wide vehicle crossing 3 m ahead at 0.5 m/s: heading first, the filter slowed a 5 m/s UAV to a quarter
    of its speed on its heading (three quarters of its progress lost); by progress, it turns 15 degrees at speed (3%)."""
    crossing = Neighbour(np.array([3.0, -1.0]), np.array([0.0, 0.5]), 0.6)
    view = Observation(np.zeros(2), np.array([5.0, 0.0]), 0.6, 5.0, 0.0, np.array([10.0, 0.0]), False, 0.05, (crossing,))
    by_heading = SafetyFilter(StraightAvoider(), dodge=True)
    by_heading.candidates = HEADING_FIRST
    slowed = by_heading.decide(view)
    by_progress = SafetyFilter(StraightAvoider(), dodge=True)
    assert by_progress.candidates is PROGRESS_FIRST
    turned = by_progress.decide(view)
    assert by_heading.overrides == by_progress.overrides == 1
    assert (slowed.speed, slowed.heading) == (1.25, 0.0)
    assert turned.speed == 5.0 and turned.heading == pytest.approx(math.radians(15))
    velocity = turned.speed * np.array([math.cos(turned.heading), math.sin(turned.heading)])
    escape = 2 * by_progress.horizon_for(view)
    assert time_to_conflict(crossing.position, crossing.velocity - velocity, 1.2 + by_progress.margin)[0] > escape


def test_candidates_by_progress_put_a_30_degree_turn_at_speed_before_slowing_and_stopping_last():
    order = list(zip(np.degrees(PROGRESS_FIRST.turns).round().astype(int), PROGRESS_FIRST.speeds))
    assert order[:6] == [(0, 1.0), (15, 1.0), (-15, 1.0), (30, 1.0), (-30, 1.0), (0, 0.75)]
    assert order[-1] == (0, 0.0) and sorted(order) == sorted(zip(np.degrees(HEADING_FIRST.turns).round().astype(int), HEADING_FIRST.speeds))
    assert SafetyFilter(StraightAvoider()).candidates is HEADING_FIRST  # GA3C-CADRL's regime keeps its order
