"""A way round the static things a stalled vehicle senses (`sim_vehicles.avoider.way_round`, the drl avoider's detour)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.geometry import rectangle_distance
from sim_vehicles.avoider.env import LEARNER
from sim_vehicles.avoider.evaluate import run_case
from sim_vehicles.avoider.regime import Case
from sim_vehicles.avoider.base import NeighbourList, Observation
from sim_vehicles.avoider.way_round import REACHED, sensed_obstacles, way_round

# two blocks that touch: a wall from y = -0.8 to 18.2 with a pocket on its east side
POCKET = np.array([[-7.0, -0.8, 4.2, 9.1], [-5.2, 6.8, 1.8, 18.2]])
RADIUS = 0.6


def clear_of(points: np.ndarray, rects: np.ndarray, radius: float) -> bool:
    return bool((rectangle_distance(points, rects) >= radius).all())


def test_the_first_corner_is_round_the_wall_and_in_sight():
    here, goal = np.array([3.5, 12.5]), np.array([-8.8, 12.5])
    assert not clear_of(np.linspace(here, goal, 200), POCKET, RADIUS)  # the straight line runs into the wall
    corner = way_round(here, goal, POCKET, RADIUS)
    assert corner is not None
    assert corner[1] > POCKET[1, 3]  # at the top of the wall, the short way (not down into the pocket)
    assert clear_of(corner, POCKET, RADIUS)
    assert clear_of(np.linspace(here, corner, 200), POCKET, RADIUS)  # flown straight, it keeps the radius


def test_nothing_to_go_round_when_the_target_is_in_sight():
    assert way_round(np.array([3.5, 20.0]), np.array([-8.8, 20.0]), POCKET, RADIUS) is None
    assert way_round(np.array([3.5, 12.5]), np.array([-8.8, 12.5]), np.zeros((0, 4)), RADIUS) is None


def test_a_vehicle_pressed_against_the_wall_is_shown_the_way_on_from_the_free_space_beside_it():
    # 0.65 m from the wall: outside its radius, inside the grid's clearance, within REACHED of a free cell. Shown
    # that cell, it was reached at once, and in a gap between two blocks the filter (which looks past the cell)
    # turned the vehicle back and forth between two cells until its time ran out (a validation case)
    pressed = np.array([2.45, 12.5])
    out = way_round(pressed, np.array([-8.8, 12.5]), POCKET, RADIUS)
    assert out is not None and out[1] > POCKET[1, 3]  # round the top of the wall
    assert clear_of(np.linspace(pressed, out, 200), POCKET, RADIUS)


def test_a_vehicle_deeper_in_the_clearance_is_first_led_out_to_free_space():
    deep = np.array([2.2, 12.5])  # farther than REACHED from the nearest free cell
    out = way_round(deep, np.array([-8.8, 12.5]), POCKET, RADIUS)
    assert out is not None and REACHED < np.hypot(*(out - deep)) < 1.0 and rectangle_distance(out, POCKET).min() > 0.65


def test_the_drl_avoider_gets_out_of_the_pocket():
    # case 47 of the 4-agent test set (seed 7704): the 1 m/s UAV from the east meets the others and ends in the
    # pocket, where turning left (the detour without a way round) led it down into the pocket until time ran out
    start = np.array([[-8.7738, -12.4792], [8.7738, -4.1597], [-8.7738, 4.1597], [8.7738, 12.4792]])
    rects = np.array([[-6.9826, -0.8047, 4.1847, 9.1241], [-5.2375, 6.7847, 1.8192, 18.1738], [-5.5518, -0.5654, 5.3445, 8.8849]])
    case = Case(start, start * [-1.0, 1.0], np.array([5.0, 5.0, 5.0, 1.0]), np.full(4, RADIUS), np.full(4, LEARNER), rects)
    result = run_case(case, "drl", 0.05)
    assert result["outcome"] == "success"


def test_a_vehicle_parked_by_the_wall_is_part_of_the_map():
    # parked at (-6, -1) next to the block's corner (-5.5, 0.2): the gap between them is too narrow to pass
    near = NeighbourList(np.array([[-6.0, -1.0], [-2.0, -3.0]]), np.array([[0.0, 0.0], [1.0, 0.0]]), np.full(2, RADIUS), ["vehicle"] * 2)
    block = np.array([[-5.5, 0.2, -0.1, 3.3]])
    obs = Observation(np.array([-4.2, -1.6]), np.zeros(2), RADIUS, 1.0, 0.0, np.array([-6.6, 4.6]), True, 0.05, near, block)
    obstacles = sensed_obstacles(obs)
    np.testing.assert_allclose(obstacles, [block[0], [-6.6, -1.6, -5.4, -0.4]])  # the mover is not an obstacle
    corner = way_round(obs.position, obs.waypoint, obstacles, RADIUS)
    assert corner is not None and corner[1] < -1.0 - 2 * RADIUS  # round the parked vehicle's far side
    bare = Observation(obs.position, obs.velocity, RADIUS, 1.0, 0.0, obs.waypoint, True, 0.05, near)
    assert len(sensed_obstacles(bare)) == 0  # no building or strong wind in sight: nothing to go round


def test_the_lead_out_point_stays_put_as_the_vehicle_moves():
    # two nearby positions inside the clearance of a wall: the same free cell leads both out (the local grid
    # once moved with the vehicle, and the nearest free cell jumped from one side of it to the other)
    wall, goal = np.array([[0.0, -5.0, 2.0, 5.0]]), np.array([6.0, 0.0])
    first = way_round(np.array([-0.66, 0.03]), goal, wall, RADIUS)
    second = way_round(np.array([-0.70, 0.06]), goal, wall, RADIUS)
    assert first is not None and second is not None
    np.testing.assert_allclose(first, second)


def test_a_target_inside_a_block_is_flown_to_along_the_wall():
    # the pursuit point of a leg through a building lies inside it: the vehicle is led along the wall to the
    # free point nearest it (once it was shown nothing, and the target pressed it into the wall)
    wall, here, inside = np.array([[-10.0, 0.0, 10.0, 4.0]]), np.array([-5.0, -1.5]), np.array([3.0, 1.0])
    along = way_round(here, inside, wall, RADIUS)
    assert along is not None
    assert along[0] == pytest.approx(3.0, abs=0.25) and -1.5 < along[1] < -RADIUS
    assert clear_of(np.linspace(here, along, 200), wall, RADIUS)


def test_a_near_corner_is_kept_when_the_way_on_cuts_the_block():
    # just past the block's south-east corner, the next corner (south-west) is not in sight: cutting across
    # would graze the block, so the near corner comes first
    block, here = np.array([[0.0, 0.0, 4.0, 4.0]]), np.array([4.85, -0.1])
    corner = way_round(here, np.array([-2.0, 2.0]), block, RADIUS)
    assert corner is not None and np.hypot(*(corner - here)) < 1.0
    assert clear_of(np.linspace(here, corner, 200), block, RADIUS)


# three blocks: A and C merge into a wall, B meets C's bottom with a 0.1 m gap; under C, between A and B,
# a pocket opens downwards (validation case 117 of 10 agents, seed 9910)
THREE = np.array([[-10.0, -4.9, -6.6, 4.4], [-3.2, -12.4, 8.2, -1.9], [-7.6, -1.8, 2.2, 5.7]])


def test_a_target_inside_a_block_is_replaced_by_where_the_line_to_the_waypoint_comes_out():
    waypoint = np.array([20.8, 13.9])
    # from either end of its run under A, the pursuit point 10 m on lies inside C: the free point nearest it
    # is in the pocket, which the way round led the vehicle into from one end and out of from the other
    corners = []
    for here in (np.array([-10.11, -5.87]), np.array([-6.38, -5.87])):
        inside = here + (waypoint - here) * (10.0 / np.hypot(*(waypoint - here)))
        assert not clear_of(inside, THREE, RADIUS)
        corners.append(way_round(here, inside, THREE, RADIUS, toward=waypoint))
    assert all(c is not None and c[0] < THREE[0, 0] for c in corners)  # both go west, round A: one way, not back and forth
    nearest = way_round(np.array([-10.11, -5.87]), np.array([-1.68, -0.48]), THREE, RADIUS)  # without the waypoint
    assert nearest is not None and nearest[0] > THREE[0, 0]  # the nearest free point: east, into the pocket


def test_the_last_corner_is_kept_until_the_target_is_in_sight():
    # a vehicle within reach of the corner it was led to, but still below the block's top: shown nothing,
    # it slid back down the wall (validation case 131 of 2 agents, seed 9902)
    block, here, target = np.array([[0.1, -6.4, 4.2, 3.0]]), np.array([5.12, 3.35]), np.array([-4.88, 3.77])
    assert not clear_of(np.linspace(here, target, 200), block, RADIUS)
    corner = way_round(here, target, block, RADIUS)
    assert corner is not None and np.hypot(*(corner - here)) < 1.0 and corner[1] > block[0, 3] + RADIUS
    assert way_round(np.array([4.8, 3.9]), target, block, RADIUS) is None  # over the top the target is in sight


def test_a_way_out_a_little_wider_than_the_vehicle_is_found():
    # a pocket closed on three sides whose only way out is a 1.52 m gap between two blocks, for a 1.2 m UAV:
    # a grid whose cells add more than 0.16 m to the clearance closes it, and the vehicle stayed in the pocket
    rects = np.array([[-4.99, -10.88, 4.33, -1.35], [-6.67, -4.15, -3.29, 3.23], [-5.52, 4.75, 6.42, 11.72]])
    here, goal = np.array([-1.0, 1.5]), np.array([-12.0, 1.5])
    corner = way_round(here, goal, rects, RADIUS)
    assert corner is not None
    assert corner[1] > 1.5 and corner[0] < here[0]  # up and west, towards the gap (x < -3.29, 3.23 < y < 4.75)
    assert clear_of(np.linspace(here, corner, 200), rects, RADIUS)


# two blocks with a 1.57 m gap between them, a 5 m/s UAV parked at its goal east of the gap's mouth (as the
# square of its radius), and a 1 m/s UAV beside the mouth bound west through it (validation case 53 of 2
# agents, seed 99001)
GAP = np.array([[5.1231, -1.2548, 10.3485, 2.0587], [-2.935, 3.6274, 6.6107, 7.5], [7.6249, 4.164, 8.8249, 5.364]])
THROUGH_THE_GAP = np.array([3.0896, 0.6193])


def test_a_corner_within_reach_is_passed_over_for_the_way_on():
    # 0.14 m from the free cell that leads into the gap: shown that cell, the vehicle had reached it at once and
    # was shown it again every step, while its filter (looking past the cell into the block) kept it from it
    here = np.array([6.755, 2.901])
    corner = way_round(here, THROUGH_THE_GAP, GAP, RADIUS, toward=THROUGH_THE_GAP)
    assert corner is not None and np.hypot(*(corner - here)) > REACHED
    assert corner[0] < GAP[0, 0] + 0.5 and GAP[0, 3] + RADIUS < corner[1] < GAP[1, 1] - RADIUS  # on, through the gap
    assert clear_of(np.linspace(here, corner, 200), GAP, RADIUS)


def test_the_drl_avoider_flies_through_the_gap():
    agents = np.array([[7.1374, -4.936, 8.2249, 4.764, 5.0, 0.6], [0.8745, 9.369, 3.0896, 0.6193, 1.0, 0.6]])
    case = Case(agents[:, :2], agents[:, 2:4], agents[:, 4], agents[:, 5], np.full(2, LEARNER), GAP[:2])
    assert run_case(case, "drl", 0.05)["outcome"] == "success"
