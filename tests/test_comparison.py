"""The with/without-SNE study: profiles, cached cells, pairing, seeds statistics, the report, the CLI."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest
import torch

from sne_kornia.engine.comparison import (
    PROFILES,
    DataSpec,
    NetworkSpec,
    Profile,
    aggregate,
    cell_config,
    cell_key,
    get_profile,
    mean_std,
    plan_cells,
    run_study,
    verdict,
    write_report,
)
from sne_kornia.metrics import METRIC_NAMES


def tiny_profile(**train) -> Profile:
    return Profile(
        name="tiny",
        description="test",
        data=DataSpec(size=(32, 96), frames=10, shift_frames=3),
        train={
            "optimizer": "adamw",
            "lr": 3e-3,
            "max_steps": 3,
            "batch_size": 2,
            "warmup_steps": 1,
            "schedule": "cosine",
            "augment": False,
            "patience": 0,
            **train,
        },
        networks={"unet": (NetworkSpec(model_kwargs={"base_width": 4}), ("depth", "sne-depth"))},
        seeds=(0, 1),
        ablation=({"setup": "sne-rgbd", "backbone": "resnet18", "decoder": "none"},),
    )


def test_profiles_plan_every_cell_of_the_paper_matrix():
    cpu = get_profile("cpu")
    cells = plan_cells(cpu)
    main = [c for c in cells if c.table == "main"]
    # 6 single-modal networks x 3 setups + 5 fusion networks x 2 setups, each at every seed
    assert len(main) == (6 * 3 + 5 * 2) * len(cpu.seeds) and len(cpu.seeds) >= 3
    assert {c.arch for c in main} == set(cpu.networks) and len(cpu.networks) == 11
    assert any(c.table == "ablation" for c in cells)
    assert set(PROFILES) == {"cpu", "paper", "demo"}
    with pytest.raises(ValueError, match="unknown comparison profile 'gpu'"):
        get_profile("gpu")
    # a with-SNE cell starts from its partner's initial shared layers
    sne = next(c for c in main if c.setup == "sne-depth")
    assert cell_config(cpu, sne).init_shared_from == "depth"
    assert cell_config(cpu, next(c for c in main if c.setup == "rgb")).init_shared_from is None


def test_mean_std_and_verdict():
    assert mean_std([1.0, 3.0]) == (2.0, pytest.approx(2**0.5))
    assert mean_std([5.0]) == (5.0, 0.0)
    assert verdict(0.05, 0.01, 3, 3) == "helps"
    assert verdict(-0.05, 0.01, 3, 3) == "hurts"
    assert verdict(0.05, 0.01, 2, 3) == "within noise"  # one seed disagrees
    assert verdict(0.01, 0.05, 3, 3) == "within noise"  # smaller than its spread
    assert verdict(0.05, 0.0, 1, 1) == "one seed"


def _record(setup, seed, f, table="main"):
    scores = {m: f for m in METRIC_NAMES}
    return {
        "table": table,
        "arch": "net",
        "variant": "",
        "setup": setup,
        "seed": seed,
        "test": scores,
        "shift": {m: f / 2 for m in METRIC_NAMES},
    }


def test_aggregate_pairs_deltas_by_seed():
    records = [
        _record("depth", 0, 0.80),
        _record("depth", 1, 0.70),
        _record("sne-depth", 0, 0.90),
        _record("sne-depth", 1, 0.75),
        _record("sne-depth", 2, 0.99),
    ]
    rows = {r["setup"]: r for r in aggregate(records)}
    assert rows["depth"]["seeds"] == [0, 1] and rows["sne-depth"]["seeds"] == [0, 1, 2]
    assert rows["depth"]["test_fscore_mean"] == pytest.approx(0.75)
    sne = rows["sne-depth"]
    assert sne["paired_seeds"] == [0, 1]  # seed 2 has no partner: not in the delta
    assert sne["test_delta_fscore_mean"] == pytest.approx(0.075)
    assert sne["test_delta_fscore_std"] == pytest.approx(mean_std([0.10, 0.05])[1])
    assert sne["shift_delta_fscore_mean"] == pytest.approx(0.0375)
    assert sne["test_delta_held"] == 2 and sne["test_verdict"] == "helps"
    assert "test_delta_fscore_mean" not in rows["depth"]


@pytest.mark.slow
def test_study_runs_caches_resumes_and_reports(tmp_path, monkeypatch, capsys):
    profile = tiny_profile()
    out = tmp_path / "study"
    records = run_study(profile, out, tables=("main",), progress=False)
    assert len(records) == 4
    # before training, what the sitting will do; as each cell finishes, its scores (a log file shows both)
    said = capsys.readouterr().err
    assert "compare --profile tiny: 4 cells, 0 done, 4 to train; 4 with no done cell of their kind yet." in said
    for k in range(1, 5):
        assert f"cell {k}/4 trained: unet/" in said
    r = records[0]
    assert (
        f"unet/{r['setup']} seed {r['seed']}: test F {100 * r['test']['fscore']:.1f} %, shift F "
        f"{100 * r['shift']['fscore']:.1f} %, best epoch {r['best_epoch']}, "
    ) in said
    for r in records:
        assert set(r["test"]) >= set(METRIC_NAMES) and set(r["shift"]) >= set(METRIC_NAMES)
        assert r["steps"] == 3 and r["key"] in r["run_dir"]
        # a finished cell keeps best.pt, not last.pt (never resumed; it would triple the disk a study takes)
        assert (Path(r["run_dir"]) / "best.pt").is_file() and not (Path(r["run_dir"]) / "last.pt").exists()
    # pairing: the sne-depth cell of seed 0 started from the depth cell's initial weights wherever shapes agree
    sne = next(r for r in records if r["setup"] == "sne-depth" and r["seed"] == 0)
    cfg = json.loads((tmp_path / "study" / "cells" / sne["run_dir"].split("/")[-1] / "config.json").read_text())
    assert cfg["init_shared_from"] == "depth" and cfg["max_steps"] == 3

    # a re-run trains nothing
    import sne_kornia.engine.trainer as trainer

    def no_training(*a, **k):
        raise AssertionError("a cached cell was trained again")

    monkeypatch.setattr(trainer, "train", no_training)
    again = run_study(profile, out, tables=("main",), progress=False)
    assert sorted(r["key"] for r in again) == sorted(r["key"] for r in records)
    said = capsys.readouterr().err
    assert "4 cells, 4 done, 0 to train." in said and "trained:" not in said
    # a third seed planned: its two cells are projected at the pace of the done cells of their setups
    from sne_kornia.engine.comparison.budget import machine_seconds
    from sne_kornia.engine.comparison.study import plan_line, select_cells

    three = dataclasses.replace(profile, seeds=(0, 1, 2))
    text, todo = plan_line(three, out, select_cells(three, ("main",)))
    quiet = sum(min(machine_seconds(r) for r in records if r["setup"] == s) for s in ("depth", "sne-depth"))
    assert f"6 cells, 4 done, 2 to train; about {quiet / 60:.1f} min of this machine's cores for 2 of them" in text
    assert [c.seed for c in todo] == [2, 2]
    # anything that changes the result changes the key: this cell is not reused
    changed = tiny_profile(lr=1e-3)
    with pytest.raises(AssertionError, match="trained again"):
        run_study(changed, out, tables=("main",), seeds=(0,), progress=False)
    monkeypatch.undo()

    doc = write_report(profile, out, tmp_path / "doc" / "comparison.md", tables=("main", "ablation"))
    text = doc.read_text()
    assert "in-distribution test" in text and "lighting-shift test" in text
    assert "| unet | sne-depth | 2 |" in text
    # the machine time the cells took: their wall times x threads / cores, as the report says
    cells = [json.loads(p.read_text()) for p in (out / "cells").glob("*/cell.json")]
    machine_h = sum(c["wall_s"] * c["threads"] / c["cores"] for c in cells) / 3600
    assert f"about {machine_h:.2f} h of the machine" in text
    # the whole plan projected from the done cells (the ablation kind has none: said, not guessed)
    assert "The whole plan (5 cells)" in text and "1 planned cell has no done cell of its kind yet" in text
    # ... and per network in the speed table: 4 planned unet cells, each at the quietest done cell of its setup
    unet_h = sum(min(c["wall_s"] * c["threads"] / c["cores"] for c in cells if c["setup"] == s) * 2
                 for s in ("depth", "sne-depth")) / 3600  # fmt: skip
    assert f"| 4 | {unet_h:.2f} |" in text
    # ... and which machine trained them (a study may span sittings on different machines)
    from sne_kornia.engine.host import cpu_name

    assert {c["cpu"] for c in cells} == {f"{cpu_name()}, {os.cpu_count()} CPUs"}
    assert f"Cells trained on: {cpu_name()}, {os.cpu_count()} CPUs (4 cells);" in text
    assert "Cells not run yet" in text and "ablation roadseg resnet18 none: sne-rgbd/s0" in text
    figs = tmp_path / "doc" / "comparison"
    for name in ("delta_fscore.png", "sheet_unet.png", "radar_unet_test.png", "radar_unet_shift.png"):
        assert (figs / name).stat().st_size > 1000, name


def test_paired_cells_share_the_initial_shared_layers(tmp_path, tiny_cfg, toy_sets):
    from sne_kornia.engine.distributed import init_distributed
    from sne_kornia.engine.trainer import Trainer

    def initial(folder, setup, partner):
        cfg = tiny_cfg(
            tmp_path / folder, arch="unet", setup=setup, model_kwargs={"base_width": 4}, init_shared_from=partner
        )
        return Trainer(cfg, init_distributed("cpu"), datasets=toy_sets()).model.state_dict()

    depth, sne = initial("a", "depth", None), initial("b", "sne-depth", "depth")
    same = [k for k in depth if depth[k].shape == sne[k].shape]
    differ = [k for k in depth if depth[k].shape != sne[k].shape]
    assert differ and len(same) > 10 * len(differ)  # only the input layer's shape depends on the input
    assert all(torch.equal(depth[k], sne[k]) for k in same)
    unpaired = initial("c", "sne-depth", None)
    assert not all(torch.equal(depth[k], unpaired[k]) for k in same)


def test_compare_cli_needs_a_profile_or_a_recipe(tmp_path, capsys):
    from sne_kornia.cli import main

    assert main(["compare", "-o", str(tmp_path), "--no-progress"]) == 2
    assert "--profile cpu|paper" in capsys.readouterr().err
    assert main(["compare", "--profile", "gpu", "-o", str(tmp_path), "--no-progress"]) == 2
    assert "unknown comparison profile 'gpu'" in capsys.readouterr().err


def test_a_cell_in_training_elsewhere_is_not_trained_twice(tmp_path):
    from filelock import FileLock

    from sne_kornia.engine.comparison import prepare_data, run_cell
    from sne_kornia.engine.comparison.cells import cell_dir

    profile = tiny_profile()
    manifest = prepare_data(profile, tmp_path, progress=False)
    cell = plan_cells(profile, ("main",))[0]
    folder = cell_dir(tmp_path, cell, cell_key(cell_config(profile, cell), manifest["digest"]))
    folder.mkdir(parents=True)
    with FileLock(str(folder / ".cell.lock")):
        with pytest.raises(RuntimeError, match="being trained by another process"):
            run_cell(profile, cell, tmp_path, manifest)
    assert not (folder / "last.pt").exists()


def test_data_of_another_generator_version_is_refused(tmp_path):
    from sne_kornia.engine.comparison import prepare_data

    profile = tiny_profile()
    manifest = prepare_data(profile, tmp_path, progress=False)
    path = tmp_path / "data" / "manifest.json"
    path.write_text(json.dumps({**manifest, "generator": "1.0"}))
    with pytest.raises(ValueError, match="version '1.0' of the scene generator"):
        prepare_data(profile, tmp_path, progress=False)


def test_radar_plot_says_where_its_axes_start(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from sne_kornia.engine.plots import radar_plot

    titles = []
    real = Figure.savefig

    def keep_title(self, *a, **k):
        titles.append(self.axes[0].get_title())
        return real(self, *a, **k)

    monkeypatch.setattr(Figure, "savefig", keep_title)
    scores = dict(accuracy=0.9, precision=0.8, recall=0.85, fscore=0.82, iou=0.7)
    radar_plot({"rgbd": scores}, tmp_path / "a.png", title="net")
    radar_plot({"rgbd": scores}, tmp_path / "b.png", title="net", r_min=0.0)
    assert titles == ["net\n(radius from 60 % to 100 %)", "net"]


def _keep_what_a_repository_keeps(src: Path, dst: Path) -> None:
    """Copy a study folder as the repository's .gitignore keeps one under studies/: no checkpoints, no frames."""
    import shutil

    for path in src.rglob("*"):
        rel = path.relative_to(src)
        top = rel.parts[0]
        kept = (top == "data" and rel.name == "manifest.json") or (
            top == "cells" and len(rel.parts) >= 3 and rel.parts[2] in ("cell.json", "metrics.jsonl", "predictions")
        )
        if kept and path.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dst / rel)


def test_a_study_kept_without_checkpoints_and_data_reports_and_continues(tmp_path, monkeypatch):
    import subprocess

    profile = tiny_profile()
    out, kept = tmp_path / "study", tmp_path / "kept"
    records = run_study(profile, out, tables=("main",), progress=False)
    for r in records:  # every cell keeps its masks of the pictured frames (two per test condition)
        masks = sorted(p.name for p in (Path(r["run_dir"]) / "predictions").glob("*.png"))
        assert len(masks) == 4 and sum(m.startswith("test-") for m in masks) == 2, masks
    full = write_report(profile, out, tmp_path / "a" / "comparison.md", pictures=False).read_text()
    _keep_what_a_repository_keeps(out, kept)
    assert not list(kept.rglob("*.pt")) and not (kept / "data" / "indist").exists()

    # the kept folder reports the same tables and draws its sheets from the kept masks
    import sne_kornia.engine.trainer as trainer

    def no_training(*a, **k):
        raise AssertionError("a kept cell was trained again")

    monkeypatch.setattr(trainer, "train", no_training)
    doc = write_report(profile, kept, tmp_path / "b" / "comparison.md")
    text = doc.read_text()
    table = full[full.index("## Main matrix") : full.index("## Training speed")]
    assert table in text and "(no sheet" not in text
    assert (doc.parent / "comparison" / "sheet_unet.png").stat().st_size > 1000
    # ... and continues: the data are generated again (same digest), no finished cell is trained again
    assert len(run_study(profile, kept, tables=("main",), progress=False)) == 4

    # data generated again that differ from the cells' (another CPU's floating point) are refused, not silently
    # mixed in; accepted on request, with the regeneration recorded and reported
    import shutil

    import sne_kornia.engine.comparison.cells as cells

    for name in ("indist", "shift"):
        shutil.rmtree(kept / "data" / name)
    monkeypatch.setattr(cells, "_digest_folder", lambda root: "f" * 16)
    recorded = json.loads((kept / "data" / "manifest.json").read_text())["digest"]
    with pytest.raises(ValueError, match=f"cells were trained on data with digest {recorded}.*--accept-regenerated"):
        run_study(profile, kept, tables=("main",), progress=False)
    assert not (kept / "data" / "indist").exists()  # a later call does not take the refused data for verified
    assert len(run_study(profile, kept, tables=("main",), progress=False, accept_regenerated_data=True)) == 4
    manifest = json.loads((kept / "data" / "manifest.json").read_text())
    assert manifest["digest"] == recorded and [g["digest"] for g in manifest["regenerated"]] == ["f" * 32]
    text = write_report(profile, kept, tmp_path / "c" / "comparison.md", pictures=False).read_text()
    assert f"the cells saw: {recorded} (4 cells; as first generated)." in text

    # the repository's .gitignore keeps exactly these files of a study folder under studies/
    repo = Path(__file__).resolve().parents[1]
    paths = {
        "studies/cpu/cells/c/cell.json": False,
        "studies/cpu/cells/c/metrics.jsonl": False,
        "studies/cpu/cells/c/predictions/test-0.png": False,
        "studies/cpu/data/manifest.json": False,
        "studies/cpu/cells/c/best.pt": True,
        "studies/cpu/cells/c/last.pt": True,
        "studies/cpu/data/indist/training/image_2/x.png": True,
    }
    try:
        got = subprocess.run(
            ["git", "check-ignore", "--no-index", *paths], cwd=repo, capture_output=True, text=True, check=False
        )
    except FileNotFoundError:
        pytest.skip("git is not installed")
    if got.returncode > 1:
        pytest.skip(f"not a git checkout: {got.stderr.strip()}")
    assert set(got.stdout.split()) == {p for p, ignored in paths.items() if ignored}


def test_the_plan_is_projected_from_the_quietest_done_cell_of_each_kind():
    from sne_kornia.engine.comparison.budget import machine_seconds, project_plan
    from sne_kornia.engine.comparison.cells import Cell

    def rec(setup, seed, wall, cpu="amd", threads=1, cores=2, table="main", variant=""):
        return dict(table=table, arch="net", variant=variant, setup=setup, seed=seed, wall_s=wall, threads=threads,
                    cores=cores, cpu=cpu)  # fmt: skip

    assert machine_seconds(rec("depth", 0, 100.0, threads=2, cores=4)) == 50.0
    # resumed after a kill: the wall time covers the last sitting only, the epochs' times all of them
    assert machine_seconds({**rec("depth", 0, 30.0), "train_time_s": 90.0}) == 45.0
    planned = [Cell("main", "net", s, seed) for seed in (0, 1, 2) for s in ("depth", "sne-depth")]
    planned.append(Cell("ablation", "net", "depth", 0, variant="r18 none"))
    records = [
        rec("depth", 0, 400.0),  # ran beside other work: slower than seed 1
        rec("depth", 1, 200.0),
        rec("sne-depth", 0, 300.0),
        rec("sne-depth", 1, 10.0, cpu="another machine"),  # a faster machine's cell does not count here
    ]
    seconds, unknown = project_plan(planned, records, cpu="amd")
    # every depth cell at seed 1's 100 s of the machine, every sne-depth cell at 150 s; the ablation kind has none
    assert seconds == pytest.approx(3 * 100.0 + 3 * 150.0)
    assert unknown == [planned[-1]]
    # no cell of this machine done: the other machines' cells project the plan
    seconds, _ = project_plan(planned, records, cpu="a third machine")
    assert seconds == pytest.approx(3 * 100.0 + 3 * 5.0)


def test_a_network_can_train_with_its_own_budget_shared_by_its_pairs():
    base = tiny_profile()
    spec, setups = base.networks["unet"]
    longer = NetworkSpec(model_kwargs=spec.model_kwargs, train={"max_steps": 6, "warmup_steps": 2})
    profile = Profile(**{**base.__dict__, "networks": {"unet": (longer, setups), "segnet": (NetworkSpec(), setups)}})
    cells = plan_cells(profile)
    cfgs = {(c.table, c.arch, c.setup, c.seed): cell_config(profile, c) for c in cells}
    # both setups of the pair get the network's budget; the other network and the ablation keep theirs
    assert {cfgs["main", "unet", s, 0].max_steps for s in setups} == {6}
    assert cfgs["main", "unet", "depth", 0].warmup_steps == 2 and cfgs["main", "unet", "depth", 0].lr == 3e-3
    assert cfgs["main", "segnet", "depth", 0].max_steps == 3
    assert cfgs["ablation", "roadseg", "sne-rgbd", 0].max_steps == 3
    assert "trained with max_steps=6, warmup_steps=2" in longer.describe()
    # the budget is part of the cell's result, hence of its key
    plain = next(c for c in plan_cells(base) if c.arch == "unet" and c.setup == "depth" and c.seed == 0)
    assert cell_key(cell_config(profile, plain), "d") != cell_key(cell_config(base, plain), "d")
