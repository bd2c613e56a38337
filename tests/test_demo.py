from __future__ import annotations

import pytest

from sne_kornia import demo, io


def test_normals_demo_writes_sheet_and_scores(tmp_path):
    report = demo.run_normals_demo(tmp_path / "demo", size=(60, 200))
    sheet = report["sheet"]
    assert sheet == tmp_path / "demo" / "normals.png" and sheet.is_file()
    img = io.read_rgb(sheet)
    assert img.shape[0] > 200 and img.shape[1] > 200 and img.std() > 0.05
    results = report["results"]
    assert list(results)[0].startswith("default: ") and "kornia depth_to_normals" in results
    assert "sne (fd 3)" in results
    assert {"3f2n-mean (fd 3)", "3f2n-median (fd 3)"} <= set(results)
    for name, r in results.items():
        # interior pixels of planes and boxes are exact up to rounding; curved poles and small objects are not
        assert 0.0 <= r["median"] < 0.5, name
        assert r["mean"] < 5.0 and r["<11.25"] > 0.9, name
        assert r["mean_all"] >= r["mean"] and 0.5 < r["coverage_all"] <= 1.0, name
    table = demo.format_table(results)
    assert table.count("\n") == len(results) + 1 and "sne (fd 3)" in table


def test_demo_main(tmp_path, capsys):
    assert demo.main(["--out", str(tmp_path / "o"), "--size", "40x120", "--normals-only"]) == 0
    out = capsys.readouterr().out
    assert "| sne (fd 3) |" in out and (tmp_path / "o" / "normals.png").is_file()


def test_training_demo_pairs_rgbd_and_sne_rgbd_over_seeds(tmp_path):
    from dataclasses import replace

    from sne_kornia.engine.comparison import DataSpec, NetworkSpec, get_profile

    # the demo's study at a test's size: a tiny U-Net in its two fusion setups instead of RoadSeg-18
    small = replace(
        get_profile("demo"),
        data=DataSpec(size=(32, 96), frames=10, shift_frames=2),
        train={**get_profile("demo").train, "max_steps": 2, "batch_size": 2},
        networks={"unet": (NetworkSpec(model_kwargs={"base_width": 4}), ("rgbd", "sne-rgbd"))},
    )
    report = demo.run_training_demo(tmp_path / "t", profile=small, jobs=1, progress=False)
    rows = {r["setup"]: r for r in report["rows"]}
    assert set(rows) == {"rgbd", "sne-rgbd"} and rows["sne-rgbd"]["paired_seeds"] == [0, 1]
    by = {(r["setup"], r["seed"]): r for r in report["records"]}
    for cond in ("test", "shift"):
        deltas = [by[("sne-rgbd", s)][cond]["fscore"] - by[("rgbd", s)][cond]["fscore"] for s in (0, 1)]
        assert rows["sne-rgbd"][f"{cond}_delta_fscore_mean"] == pytest.approx(sum(deltas) / 2)
    # the study's scores are those of the cell's best checkpoint on its test frames (10 -> 2)
    from sne_kornia.engine import model_from_checkpoint
    from sne_kornia.engine.comparison import prepare_data, study_datasets
    from sne_kornia.engine.distributed import init_distributed
    from sne_kornia.engine.evaluate import evaluate_model
    from sne_kornia.engine.loaders import make_eval_loader

    sets = study_datasets(small, prepare_data(small, tmp_path / "t" / "study", progress=False))
    for (setup, seed), r in by.items():
        model = model_from_checkpoint(f"{r['run_dir']}/best.pt")[0]
        again = evaluate_model(model, make_eval_loader(sets["test"], 2, init_distributed("cpu"), 0), "cpu")
        assert again["frames"] == r["test"]["frames"] == 2, (setup, seed)
        assert again["fscore"] == pytest.approx(r["test"]["fscore"], abs=1e-12), (setup, seed)
    text = demo.format_study(report["rows"])
    assert "lighting-shift test" in text and "| unet | sne-rgbd | 2 |" in text
    assert report["report"].is_file() and "sheet_unet.png" in report["report"].read_text()
    sheet = io.read_rgb(report["sheet"])
    assert sheet.shape[0] > 100 and sheet.std() > 0.05
