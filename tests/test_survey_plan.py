"""Grid plans, labels, CSV round trip and the floor-plan pixel ↔ world mapping."""

import math

import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.survey.plan import (
    FloorPlan,
    GridPlan,
    GridPoint,
    angle_difference,
    heading_yaw,
    letter_label,
    line_of_points,
    make_labels,
    nearest_heading,
    paper_dense_block,
    rectangular_block,
    scale_from_points,
)


def test_heading_yaw_and_nearest_heading_round_trip():
    for h in range(1, 9):
        assert nearest_heading(heading_yaw(h)) == h
        assert nearest_heading(heading_yaw(h) + math.radians(20) - 2 * math.pi) == h
    assert nearest_heading(math.radians(-22)) == 1
    assert nearest_heading(math.radians(-23)) == 8
    with pytest.raises(ValueError):
        heading_yaw(9)


def test_angle_difference_wraps_at_180():
    assert angle_difference(math.radians(179), math.radians(-179)) == pytest.approx(math.radians(-2))
    assert angle_difference(math.radians(-179), math.radians(179)) == pytest.approx(math.radians(2))
    assert angle_difference(0.0, 2 * math.pi) == pytest.approx(0.0)


def test_labels():
    assert make_labels(3) == ["P01", "P02", "P03"]
    assert make_labels(2, prefix="C", start=9) == ["C09", "C10"]
    assert [letter_label(i) for i in (0, 25, 26, 27, 701, 702)] == ["a", "z", "aa", "ab", "zz", "aaa"]
    assert make_labels(0) == []
    with pytest.raises(UserInputError):
        make_labels(2, style="roman")


@pytest.mark.parametrize("along", ["x", "y"])
def test_paper_dense_block_layout(along):
    block = paper_dense_block((10.0, 2.0), along=along)
    assert len(block) == 24
    by_label = {p.label: p for p in block}
    assert block[0].label == "a" and block[-1].label == "x"
    k = by_label["k"]
    # k's four 0.6 m neighbours are h, j, l, n (paper Fig. 19a).
    for label in "hjln":
        p = by_label[label]
        assert math.hypot(p.x - k.x, p.y - k.y) == pytest.approx(0.6)
    # Test points on the centre line; the block is 4.2 m along the corridor.
    across, along_values = ("y", "x") if along == "x" else ("x", "y")
    np.testing.assert_allclose([getattr(by_label[c], across) for c in "ehknqt"],
                               getattr(by_label["b"], across))
    assert max(getattr(p, along_values) for p in block) - min(getattr(p, along_values) for p in block) \
        == pytest.approx(4.2)
    assert all(p.kind == "dense" for p in block)
    with pytest.raises(UserInputError):
        paper_dense_block(along="z")


def test_rectangular_block_and_line():
    block = rectangular_block((0, 0), 2, 3, 1.0, spacing_y_m=-2.0, x_first=False)
    assert [(p.x, p.y) for p in block[:3]] == [(0, 0), (0, -2), (0, -4)]
    line = line_of_points((0, 0), (0, 10.8))
    assert [p.label for p in line] == ["C01", "C02", "C03", "C04"]
    assert line[-1].y == pytest.approx(10.8)
    assert len(line_of_points((0, 0), (10.0, 0))) == 3  # remainder 3.2 m left out
    with pytest.raises(UserInputError):
        rectangular_block((0, 0), 0, 3, 1.0)
    with pytest.raises(UserInputError):
        rectangular_block((0, 0), 2, 2, float("nan"))
    with pytest.raises(UserInputError):
        line_of_points((1, 1), (1, 1))


def test_plan_rejects_duplicates_and_nan_atomically():
    plan = GridPlan(paper_dense_block())
    with pytest.raises(UserInputError, match="duplicate"):
        plan.add(GridPoint("k", 5.0, 5.0))
    with pytest.raises(UserInputError, match="finite"):
        plan.extend([GridPoint("new1", 0, 0), GridPoint("new2", float("nan"), 0)])
    assert len(plan) == 24 and "new1" not in plan
    with pytest.raises(UserInputError):
        GridPlan([GridPoint("a", 0, 0), GridPoint("a ", 1, 1)])  # labels are stripped
    with pytest.raises(UserInputError):
        plan.add(GridPoint("  ", 0, 0))
    with pytest.raises(UserInputError):
        plan.add(GridPoint("q2", 0, 0, kind="hallway"))


def test_plan_edit_click_and_nearest():
    plan = GridPlan()
    assert plan.nearest(0, 0) is None
    a = plan.add_at(1.0, 2.0)
    b = plan.add_at(3.0, 2.0)
    assert (a.label, b.label) == ("M01", "M02")
    plan.update("M01", label="door", z=1.4)
    assert plan.get("door").z == 1.4 and plan.labels == ["door", "M02"]
    assert plan.add_at(0, 0).label == "M01"  # freed label is reused
    with pytest.raises(UserInputError, match="duplicate"):
        plan.update("door", label="M02")
    with pytest.raises(UserInputError):
        plan.update("door", x=float("inf"))
    with pytest.raises(UserInputError):
        plan.update("door", colour="red")
    assert plan.nearest(2.9, 2.2).label == "M02"
    assert plan.nearest(10, 10, max_distance_m=1.0) is None
    plan.remove("M02")
    with pytest.raises(UserInputError):
        plan.get("M02")


def test_csv_round_trip(tmp_path):
    plan = GridPlan(paper_dense_block() + line_of_points((0, 10), (7.2, 10)))
    path = tmp_path / "plan.csv"
    plan.save_csv(path)
    assert path.read_text().splitlines()[0] == "label,x,y,z,kind"
    loaded = GridPlan.load_csv(path)
    assert loaded.labels == plan.labels and [p.kind for p in loaded] == [p.kind for p in plan]
    np.testing.assert_allclose(loaded.positions(), plan.positions(), atol=1e-6)
    assert "0.6," in path.read_text() and "00000" not in path.read_text()
    # Optional columns, other order, blank lines, BOM.
    loaded = GridPlan.from_csv("\ufeffY,x,Label\n1,2,p\n\n3,4,q\n")
    assert [(p.label, p.x, p.y, p.z, p.kind) for p in loaded] == [
        ("p", 2.0, 1.0, 1.5, "manual"), ("q", 4.0, 3.0, 1.5, "manual")]


@pytest.mark.parametrize(("text", "message"), [
    ("label,x\na,1\n", "missing column"),
    ("label,x,y\na,1,nope\n", "line 2"),
    ("label,x,y\na,1,2\na,3,4\n", "line 3: duplicate"),
    ("label,x,y\nb,1,nan\n", "finite"),
    ("", "missing column"),
])
def test_csv_errors_are_user_errors(text, message):
    with pytest.raises(UserInputError, match=message):
        GridPlan.from_csv(text)


def test_load_missing_file_is_user_error(tmp_path):
    with pytest.raises(UserInputError):
        GridPlan.load_csv(tmp_path / "nope.csv")


def test_scale_from_points_and_errors():
    assert scale_from_points((0, 0), (300, 400), 10.0) == pytest.approx(50.0)
    with pytest.raises(UserInputError, match="same pixel"):
        scale_from_points((5, 5), (5, 5), 2.0)
    with pytest.raises(UserInputError):
        scale_from_points((0, 0), (10, 0), float("nan"))
    with pytest.raises(UserInputError):
        scale_from_points((0, float("nan")), (10, 0), 1.0)
    with pytest.raises(UserInputError):
        scale_from_points((0, 0), (10, 0), 0.0)


def test_floor_plan_default_axes_x_right_y_up():
    fp = FloorPlan.from_clicks((800, 600), (100, 500), (300, 500), 4.0, origin_px=(100, 500))
    assert fp.scale_px_per_m == pytest.approx(50.0)
    np.testing.assert_allclose(fp.world_to_pixel([1.0, 0.0]), [150, 500])
    np.testing.assert_allclose(fp.world_to_pixel([0.0, 1.0]), [100, 450])  # Y up on screen
    np.testing.assert_allclose(fp.pixel_to_world([200, 400]), [2.0, 2.0])


def test_floor_plan_rotation_and_mirror_round_trip():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-20, 20, size=(50, 2))
    # +X clicked straight up on screen: world +X is image -v, world +Y is image -u.
    fp = FloorPlan.from_clicks((1000, 1000), (0, 0), (0, 100), 1.0, origin_px=(500, 500),
                               x_axis_px=(500, 300))
    assert fp.rotation_rad == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(fp.world_to_pixel([1.0, 0.0]), [500, 400], atol=1e-9)
    np.testing.assert_allclose(fp.world_to_pixel([0.0, 1.0]), [400, 500], atol=1e-9)
    mirrored = FloorPlan((1000, 1000), 100.0, (500, 500), 0.3, mirror=True)
    for plan in (fp, mirrored):
        np.testing.assert_allclose(plan.pixel_to_world(plan.world_to_pixel(pts)), pts, atol=1e-9)
    unmirrored = FloorPlan((1000, 1000), 100.0, (500, 500), 0.3)
    y_step = mirrored.world_to_pixel([0.0, 1.0]) - mirrored.world_to_pixel([0.0, 0.0])
    plain_step = unmirrored.world_to_pixel([0, 1.0]) - unmirrored.world_to_pixel([0, 0])
    np.testing.assert_allclose(y_step, -plain_step)
    restored = FloorPlan.from_dict(fp.to_dict())
    np.testing.assert_allclose(restored.pixel_to_world([3, 4]), fp.pixel_to_world([3, 4]))


def test_floor_plan_validation():
    with pytest.raises(UserInputError):
        FloorPlan((800, 600), float("nan"))
    with pytest.raises(UserInputError):
        FloorPlan((0, 600), 10.0)
    with pytest.raises(UserInputError, match="on the origin"):
        FloorPlan.from_clicks((800, 600), (0, 0), (10, 0), 1.0, origin_px=(5, 5), x_axis_px=(5, 5))
    fp = FloorPlan((800, 600), 10.0)
    with pytest.raises(UserInputError):
        fp.pixel_to_world([float("nan"), 1.0])
    with pytest.raises(UserInputError):
        FloorPlan.from_dict({"image_size": [10, 10]})
    with pytest.raises(UserInputError, match="unknown"):
        FloorPlan.from_dict({**fp.to_dict(), "zoom": 2})
    x0, x1, y0, y1 = fp.world_extent()
    assert (x0, x1, y0, y1) == pytest.approx((0.0, 80.0, -60.0, 0.0))
