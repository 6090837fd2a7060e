"""The report's motion part: the motion table and its n/a lines, the per-horizon motion
plot, the true moving cells outlined in the window animation, the rows' styles and the
headline's nulls; on hand-built results (known answers), without running a stage."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from dynocc.report.figures import draw_figures, write_window_animation  # noqa: E402
from dynocc.report.results import mask_ablation_lines, motion_lines  # noqa: E402
from dynocc.report.tables import motion_table  # noqa: E402
from dynocc.viz.grids import OUTLINE_COLOUR, mask_boundary, outline_rgb  # noqa: E402
from dynocc.viz.rows import row_styles  # noqa: E402

MOTION = ("moving_soft_iou", "moving_mse", "occupancy_auc", "occupancy_soft_iou", "flow_epe")
OBJECTS = ("constant_velocity_objects", "constant_velocity_objects_labelled")


def _row(iou, epe=None, mse=0.01) -> dict:
    return {
        "params_m": 0,
        "mse": mse,
        "mse_se": 0.001,
        "dynamic_mse": 0.002,
        "dynamic_mse_se": 0.0001,
        "image_similarity": 6.0,
        "image_similarity_se": 0.5,
        "moving_soft_iou": iou,
        "moving_soft_iou_se": None,
        "moving_soft_iou_1s": iou,
        "moving_soft_iou_1s_se": None,
        "moving_mse": 0.2,
        "moving_mse_se": 0.01,
        "occupancy_auc": 0.8,
        "occupancy_auc_se": 0.02,
        "occupancy_soft_iou": 0.5,
        "occupancy_soft_iou_se": 0.02,
        "flow_epe": epe,
        "flow_epe_se": None,
        "latency_ms": 1.0,
        "test_windows": 3,
    }


def _curves(results: dict, steps: int) -> list[dict]:
    """Per-step rows; the moving soft-IoU of a row falls by 0.01 a step."""
    return [
        {
            "model": name,
            "step": s + 1,
            "seconds": round(0.1 * (s + 1), 2),
            "mse": row["mse"],
            "dynamic_mse": row["dynamic_mse"],
            "image_similarity": row["image_similarity"],
            **{m: None if row[m] is None else row[m] - 0.01 * s for m in MOTION},
        }
        for name, row in results.items()
        for s in range(steps)
    ]


def _table_lines(text: str) -> dict[str, list[str]]:
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    return {
        r.split(" | ")[0][2:]: [c.strip() for c in r.strip("| ").split(" | ")[1:]] for r in rows
    }


def test_motion_table_shows_nulls_as_na_with_one_line_per_reason():
    results = {
        "prednet": _row(0.3),
        "constant_velocity_last_frame": _row(0.2),
        "constant_velocity_objects_labelled": _row(0.6, epe=0.25),
    }
    text = motion_table(results, _curves(results, 10))  # 1.0 s ahead: no 1.5 s column value
    table = _table_lines(text)
    assert table["model"][:3] == [
        "moving soft-IoU 0.5 s",
        "moving soft-IoU 1.0 s",
        "moving soft-IoU 1.5 s",
    ]
    prednet = table["PredNet"]
    # 0.5 s is step 5 (0.3 - 0.04), 1.0 s step 10 (0.3 - 0.09); 1.5 s is beyond the windows
    assert prednet[0].startswith("0.26") and prednet[1].startswith("0.21")
    assert prednet[2] == "n/a" and prednet[-1] == "n/a"  # no 1.5 s; no flow forecast
    labelled = next(v for k, v in table.items() if k.startswith("labelled objects"))
    assert labelled[0].startswith("**0.56") and labelled[-1].startswith("**0.25")  # best
    assert "The moving soft-IoU at 1.5 s is n/a: the windows predict 10 steps (1.0 s)." in text
    assert (
        "Flow EPE is n/a for the rows that forecast no motion of other road users (2 of 3: "
        "all but `constant_velocity_objects_labelled`)"
    ) in text
    assert "No motion labels" not in text and "Elsewhere n/a" not in text


def test_motion_table_says_why_without_motion_labels_or_moving_cells():
    results = {"last_frame": _row(None), "constant_velocity_objects": _row(0.4)}
    results["last_frame"]["moving_mse"] = None  # no window with a moving cell
    text = motion_table(
        results,
        _curves(results, 15),
        motion_labels=False,
        source="semantickitti",
        skipped=["constant_velocity_objects_labelled"],
    )
    row = _table_lines(text)["last frame (no motion)"]
    assert row[:4] == ["n/a"] * 4 and row[-1] == "n/a"
    assert (
        "No motion labels: `semantickitti` has no labelled boxes, so flow EPE is n/a for every "
        "row and `constant_velocity_objects_labelled` was not run."
    ) in text
    assert "Elsewhere n/a: no test window has a moving cell" in text and "`last_frame`" in text
    assert "windows predict" not in text  # 15 steps reach 1.5 s
    assert "Flow EPE is n/a for the rows" not in text  # said once, by the missing labels


def test_motion_lines_rank_the_rows_and_compare_the_labelled_objects_with_the_copy():
    results = {
        "prednet": _row(0.3),
        "constant_velocity_last_frame": _row(0.2),
        "constant_velocity_objects_labelled": _row(0.6, epe=0.25),
        "last_frame": _row(None),
    }
    text = "\n".join(motion_lines(results))
    assert (
        "best first; learned rows in bold): constant_velocity_objects_labelled 0.600, "
        "**prednet** 0.300, constant_velocity_last_frame 0.200."
    ) in text
    assert "0.600, the last frame moved by the ego motion alone 0.200 (higher" in text


def test_draw_figures_writes_the_per_horizon_motion_plot(tmp_path):
    results = {
        "prednet": _row(0.3),
        "constant_velocity_last_frame": _row(0.2),
        **{name: _row(0.5, epe=0.3) for name in OBJECTS},
    }
    size, observed, steps = 16, 2, 3
    rng = np.random.default_rng(0)
    masses = rng.uniform(0, 0.5, (observed + steps, 2, size, size)).astype(np.float32)
    examples = {"ground truth": masses, **{n: masses[observed:] for n in results}}
    paths = draw_figures(
        tmp_path / "plots",
        tmp_path / "figures",
        results,
        _curves(results, steps),
        examples,
        observed,
        {"prednet": "prednet"},
    )
    assert paths["motion_curves"] == tmp_path / "plots" / "eval_by_horizon_motion.png"
    with Image.open(paths["motion_curves"]) as image:
        width, height = image.size
    assert 600 < width <= 1800 and 300 < height <= 1400
    assert paths["curves"].stat().st_size > 1000


def test_outline_marks_exactly_the_boundary_of_a_hand_made_mask():
    mask = np.zeros((7, 8), bool)
    mask[1:4, 1:5] = True  # a 3 x 4 block: its 2 inner cells are not on the boundary
    mask[6, 7] = True  # one cell in the grid's corner
    mask[5:7, 0] = True  # a bar on the left edge: off the grid counts as outside
    expected = mask.copy()
    expected[2, 2:4] = False
    assert np.array_equal(mask_boundary(mask), expected)
    rgb = np.full((7, 8, 3), 0.25)
    out = outline_rgb(rgb, mask)
    painted = np.all(out == OUTLINE_COLOUR, axis=-1)
    assert np.array_equal(painted, expected)
    assert np.all(out[~expected] == 0.25) and np.all(rgb == 0.25)  # the input is unchanged
    assert np.array_equal(outline_rgb(rgb, np.zeros((7, 8), bool)), rgb)


def _yellow_pixels(path, frame: int) -> int:
    with Image.open(path) as gif:
        gif.seek(frame)
        pixels = np.asarray(gif.convert("RGB")).reshape(-1, 3) / 255.0
    return int((np.abs(pixels - np.asarray(OUTLINE_COLOUR)).max(axis=1) < 0.1).sum())


def test_window_animation_outlines_the_true_moving_cells_on_every_panel(tmp_path):
    size, observed, steps = 24, 2, 2
    masses = np.zeros((observed + steps, 2, size, size), np.float32)
    masses[:, 1] = 0.9  # free everywhere: red, green and blue only, never yellow
    examples = {"ground truth": masses, "prednet": masses[observed:]}
    moving = np.zeros((observed + steps, size, size), bool)
    moving[:, 8:14, 8:14] = True
    shown = {"learned": "prednet"}
    write_window_animation(tmp_path / "plain.gif", examples, shown, observed)
    write_window_animation(tmp_path / "moving.gif", examples, shown, observed, moving=moving)
    # only the legend's swatch edge without the outline; with it, 2 panels x 20 boundary
    # cells, each several pixels at this scale
    assert _yellow_pixels(tmp_path / "plain.gif", 0) == 0
    outlined = _yellow_pixels(tmp_path / "moving.gif", observed + steps - 1)
    assert outlined > 2 * 20


def test_the_two_object_baselines_are_drawn_apart_from_each_other_and_the_rest():
    from dynocc.baselines import BASELINE_KINDS

    styles = row_styles(list(BASELINE_KINDS), {})
    drawn = {(s.colour, str(s.linestyle), s.marker) for s in styles.values()}
    assert len(drawn) == len(BASELINE_KINDS)
    assert styles[OBJECTS[0]].colour == styles[OBJECTS[1]].colour  # one motion, one grey


def test_headline_leaves_out_null_values_and_unevaluated_rows(tmp_path):
    from dynocc.stages.evaluate import headline, runnable_baselines

    results = {
        "constant_velocity_last_frame": {"moving_soft_iou_1s": None, "mse": 0.02},
        "constant_velocity_objects_labelled": {"moving_soft_iou_1s": 0.4, "mse": 0.01},
    }
    spec = {
        "msiou_1s": {
            "cv_objects_labelled": "constant_velocity_objects_labelled",
            "cv_last": "constant_velocity_last_frame",
        },
        "mse": {"cv_last": "constant_velocity_last_frame", "dp": "double_prong_predicted"},
    }
    out = headline(spec, results, tmp_path / "missing.json")
    assert out == {"msiou_1s": {"cv_objects_labelled": 0.4}, "mse": {"cv_last": 0.02}}
    baselines = ["last_frame", *OBJECTS]
    assert runnable_baselines(baselines, True) == (baselines, [])
    assert runnable_baselines(baselines, False) == (baselines[:2], [OBJECTS[1]])


def test_motion_table_of_short_windows_has_no_value_past_their_horizon():
    results = {"constant_velocity_objects": _row(0.5, epe=0.2)}
    text = motion_table(results, _curves(results, 2))
    row = next(v for k, v in _table_lines(text).items() if k.startswith("objects of"))
    assert row[:3] == ["n/a"] * 3 and row[-1].startswith("**0.2")
    assert "The moving soft-IoU at 0.5, 1.0, 1.5 s is n/a: the windows predict 2 steps" in text


def test_readme_block_says_which_headline_columns_read_higher_is_better():
    from dynocc.metrics import prediction_metrics
    from dynocc.report import headline_block

    label = next(m.table_label for m in prediction_metrics() if m.name == "moving_soft_iou_1s")
    old = {"mse": {"cv_last": 0.02}}
    assert "(lower is better)." in headline_block(old)
    block = headline_block({**old, "msiou_1s": {"cv_last": 0.3, "cv_objects_labelled": 0.6}})
    assert f"(lower is better; higher for {label})." in block
    assert block.splitlines()[0] == f"| model | MSE ×1e-2 | {label} |"


def _ablation_tables(none_mse: float):
    predictors = {
        name: {"family": "double_prong_flow", "ego_motion": "compensated", "mask_source": source}
        for name, source in (("flow_gt", "gt"), ("flow", "predicted"), ("flow_none", "none"))
    }
    predictors["other_none"] = {
        "family": "prednet",
        "ego_motion": "compensated",
        "mask_source": "none",
    }
    scores = (("flow_gt", 0.3, 0.2), ("flow", 0.2, 0.3), ("flow_none", 0.1, none_mse))
    results = {
        name: {
            "moving_soft_iou_1s": iou,
            "moving_soft_iou_1s_se": 0.01,
            "moving_mse": mse,
            "moving_mse_se": 0.02,
        }
        for name, iou, mse in (*scores, ("other_none", 0.9, 0.0))
    }
    return predictors, results


def test_the_mask_ablation_line_states_each_source_and_whether_the_order_holds():
    predictors, results = _ablation_tables(none_mse=0.4)
    (line, blank) = mask_ablation_lines(predictors, results)
    assert blank == ""
    assert "gt `flow_gt` 0.300 ± 0.010 / 0.200 ± 0.020" in line
    assert "none `flow_none` 0.100 ± 0.010 / 0.400 ± 0.020" in line
    assert line.count("`double_prong_flow`") == 1 and "prednet" not in line
    assert "holds." in line
    predictors, results = _ablation_tables(none_mse=0.1)  # no mask scores best on the MSE
    assert "does not hold here." in mask_ablation_lines(predictors, results)[0]
    del results["flow_none"]  # a family without every source has no line
    assert mask_ablation_lines(predictors, results) == []
