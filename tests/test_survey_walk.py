"""Walking order: serpentine over blocks, all headings before moving, skipping done, jumps."""

import itertools
import math

import pytest

from surveyor.errors import UserInputError
from surveyor.survey.plan import GridPlan, GridPoint, line_of_points, paper_dense_block
from surveyor.survey.walk import Target, WalkOrder, serpentine, walk_points


def step_lengths(points):
    return [math.hypot(b.x - a.x, b.y - a.y) for a, b in itertools.pairwise(points)]


def test_dense_block_serpentine_never_jumps():
    # 3 across (X) × 8 along (Y): rows run along Y, three of them, alternating direction.
    walked = walk_points(GridPlan(paper_dense_block(along="y")))
    assert len(walked) == 24 and len({p.label for p in walked}) == 24
    assert max(step_lengths(walked)) == pytest.approx(0.6)
    # Up the first column a…v, one step across to w, back down.
    assert "".join(p.label for p in walked[:10]) == "adgjmpsvwt"
    assert walked[-1].label == "x"


def test_rows_along_the_longer_side():
    pts = [GridPoint(f"p{i}{j}", i * 1.0, j * 1.0) for j in range(2) for i in range(5)]
    walked = serpentine(pts)
    assert [p.label for p in walked] == ["p00", "p10", "p20", "p30", "p40", "p41", "p31", "p21", "p11", "p01"]
    # Slightly misplaced points still share a row.
    jittered = [GridPoint(p.label, p.x, p.y + (0.02 if p.label == "p20" else 0)) for p in pts]
    assert [p.label for p in serpentine(jittered)] == [p.label for p in walked]


def test_blocks_chain_from_the_nearer_end():
    corridor = line_of_points((0, 0), (10.8, 0))  # C01 at x=0 … C04 at x=10.8
    dense = [GridPoint(p.label, p.x + 11.0, p.y, kind="dense")
             for p in paper_dense_block((0, -0.6), along="y")]
    walked = walk_points(GridPlan(corridor + dense))
    assert [p.label for p in walked[:4]] == ["C01", "C02", "C03", "C04"]
    assert walked[4].kind == "dense" and math.hypot(walked[4].x - 10.8, walked[4].y) < 1.5
    # Reversed: the corridor starts at its end nearest the dense block's last point.
    walked = walk_points(GridPlan(dense + corridor))
    assert walked[24].label == "C04"


def test_all_headings_at_a_point_before_moving_and_skip_done():
    order = WalkOrder(GridPlan(paper_dense_block()))
    assert len(order) == 192
    assert order.targets[:8] == tuple(Target("a", h) for h in range(1, 9))
    done = {Target("a", h) for h in (1, 2, 3)}
    assert order.next_target(done) == Target("a", 4)
    done |= {Target("a", h) for h in range(4, 9)}
    assert order.advance(done) == Target("d", 1)
    assert order.current == Target("d", 1)


def test_jump_and_continue_from_there_then_wrap_around():
    order = WalkOrder(GridPlan(paper_dense_block()))
    done = {Target("k", 1), Target("k", 2)}
    assert order.jump_to("k", done=done) == Target("k", 3)
    assert order.jump_to("k", heading=7) == Target("k", 7)
    done |= {Target("k", 7)}
    assert order.advance(done) == Target("k", 8)
    # Everything after k done: the search wraps to the beginning.
    k_index = order.position(Target("k", 8))
    done = set(order.targets[k_index:]) | {Target("k", 1), Target("k", 2)}
    assert order.advance(done) == order.targets[0]
    assert order.next_target(set(order.targets)) is None and order.current is None
    with pytest.raises(UserInputError):
        order.jump_to("nowhere")
    with pytest.raises(UserInputError):
        order.jump_to("k", heading=9)


def test_empty_plan_and_bad_headings():
    order = WalkOrder(GridPlan())
    assert len(order) == 0 and order.current is None
    assert order.next_target(set()) is None and order.advance(set()) is None
    assert WalkOrder(GridPlan([GridPoint("solo", 0, 0)]), headings=(1, 5)).targets == (
        Target("solo", 1), Target("solo", 5))
    with pytest.raises(UserInputError):
        WalkOrder(GridPlan(), headings=(1, 1))
    with pytest.raises(UserInputError):
        WalkOrder([GridPoint("a", 0, 0), GridPoint("a", 1, 0)])
    with pytest.raises(UserInputError):
        Target("a", 0)
