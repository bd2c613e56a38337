"""The lighting conditions of the generator: restricting them per data set (``conditions``), their weights, the
per-frame record, and the errors for bad values (``sne_kornia.synth.lighting``, ``generate_dataset``, CLI)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sne_kornia.synth import CONDITIONS, generate_dataset, generate_frame, sample_scene
from sne_kornia.synth import writer as synth_writer
from sne_kornia.synth.lighting import DEFAULT_WEIGHTS, condition_weights, draw_condition

TINY = (16, 48)


def test_weights_of_names_are_the_defaults_renormalised_in_canonical_order():
    w = condition_weights(["sunset", "day"])
    assert list(w) == ["day", "sunset"]
    assert w["day"] == pytest.approx(0.4 / 0.55) and w["sunset"] == pytest.approx(0.15 / 0.55)
    assert condition_weights(None) == DEFAULT_WEIGHTS
    assert condition_weights("night, fog") == condition_weights(("night", "fog"))
    shift = condition_weights(("night", "fog", "rain"))
    assert shift == pytest.approx({"night": 1 / 3, "fog": 1 / 3, "rain": 1 / 3})
    assert condition_weights({"rain": 3.0, "day": 1.0}) == {"day": 0.25, "rain": 0.75}


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (["day", "snow"], r"'snow'.*day, sunset, night, fog, rain"),
        ("dusk", r"'dusk'.*day, sunset, night, fog, rain"),
        ([], r"at least one of day, sunset, night, fog, rain"),
        (["day", "day"], r"'day' is given twice"),
        ({"day": 0.0}, r"weight of condition 'day' must be a finite number > 0, got 0.0"),
        ({"fog": float("nan")}, r"weight of condition 'fog'"),
        ({"fog": "a lot"}, r"weight of condition 'fog' must be a number"),
        ([1, 2], r"unknown lighting condition 1"),
        (5, r"conditions must be None, a sequence of names or a mapping"),
    ],
)
def test_bad_conditions_name_the_value_and_the_allowed_set(bad, match):
    with pytest.raises(ValueError, match=match):
        condition_weights(bad)
    with pytest.raises(ValueError, match=match):
        generate_frame(0, TINY, conditions=bad)


def test_condition_and_conditions_together_are_refused(tmp_path):
    with pytest.raises(ValueError, match="condition .* or conditions .* not both"):
        generate_frame(0, TINY, condition="day", conditions=["day"])
    with pytest.raises(ValueError, match="not both"):
        generate_dataset(tmp_path / "x", n=1, size=TINY, condition="fog", conditions=["fog"], progress=False)
    assert not (tmp_path / "x").exists()


def test_all_conditions_draw_the_same_frames_as_the_default():
    # One draw of the frame's generator either way, so conditions=CONDITIONS is exactly the default data.
    for seed in range(4):
        a, b = generate_frame(seed, TINY), generate_frame(seed, TINY, conditions=CONDITIONS)
        assert a["condition"] == b["condition"]
        np.testing.assert_array_equal(a["rgb"], b["rgb"])
        np.testing.assert_array_equal(a["depth"], b["depth"])


def test_restricted_conditions_follow_their_weights():
    drawn = [sample_scene(np.random.default_rng((9, i)), TINY, conditions=("day", "sunset")) for i in range(400)]
    names = [s.lighting.condition for s in drawn]
    assert set(names) == {"day", "sunset"}
    # day 0.727: 400 draws put it within +- 0.07 (3 sigma is 0.067).
    assert abs(names.count("day") / 400 - 0.4 / 0.55) < 0.07
    uniform = [draw_condition(np.random.default_rng(i), condition_weights({"night": 1, "rain": 1})) for i in range(400)]
    assert set(uniform) == {"night", "rain"} and abs(uniform.count("night") / 400 - 0.5) < 0.08


def test_order_of_the_names_does_not_change_the_frames():
    for seed in range(3):
        a = generate_frame(seed, TINY, conditions=("night", "fog", "rain"))
        b = generate_frame(seed, TINY, conditions=["rain", "night", "fog"])
        assert a["condition"] == b["condition"] in ("night", "fog", "rain")
        np.testing.assert_array_equal(a["rgb"], b["rgb"])


def test_dataset_records_each_frames_condition_and_is_deterministic(tmp_path):
    kw = dict(size=(24, 64), seed=4, n_test=2, conditions=("night", "fog", "rain"), progress=False)
    a = generate_dataset(tmp_path / "a", n=5, **kw)
    b = generate_dataset(tmp_path / "b", n=5, workers=1, **kw)
    meta = json.loads((a / "meta.json").read_text())
    assert meta["settings"]["conditions"] == pytest.approx({"night": 1 / 3, "fog": 1 / 3, "rain": 1 / 3})
    assert meta["settings"]["condition"] is None
    assert len(meta["frames"]) == 7
    for rec in meta["frames"]:
        assert rec["condition"] in ("night", "fog", "rain")
        # The record is the frame's own condition: the same frame generated alone agrees.
        index = int(rec["name"].rsplit("_", 1)[1])
        seed = (4, index) if rec["split"] == "training" else (4, 1_000_000 + index)
        assert generate_frame(seed, (24, 64), conditions=("night", "fog", "rain"))["condition"] == rec["condition"]
    for split in ("training", "testing"):
        for p in sorted((a / split / "image_2").iterdir()):
            assert p.read_bytes() == (b / split / "image_2" / p.name).read_bytes(), p
    default = generate_dataset(tmp_path / "c", n=1, size=(24, 64), seed=4, progress=False)
    assert json.loads((default / "meta.json").read_text())["settings"]["conditions"] is None


def test_cli_conditions(tmp_path, capsys):
    from sne_kornia.cli import main

    out = tmp_path / "cli"
    assert main(["synth", "--out", str(out), "--n", "4", "--size", "24x64", "--conditions", "day,sunset"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert {f["condition"] for f in meta["frames"]} <= {"day", "sunset"}
    assert list(meta["settings"]["conditions"]) == ["day", "sunset"]
    weighted = tmp_path / "w"
    assert main(["synth", "--out", str(weighted), "--n", "1", "--size", "24x64", "--conditions", "night=1,rain=3"]) == 0
    assert json.loads((weighted / "meta.json").read_text())["settings"]["conditions"] == {"night": 0.25, "rain": 0.75}
    capsys.readouterr()
    for bad, needle in (("day,snow", "'snow'"), ("night=x", "'night' must be a number"), ("day=1,fog", "NAME=WEIGHT")):
        with pytest.raises(SystemExit) as exc:
            main(["synth", "--out", str(tmp_path / "bad"), "--conditions", bad])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "--conditions" in err and needle in err, err
    assert not (tmp_path / "bad").exists()


def test_cli_error_lists_the_allowed_conditions(tmp_path, capsys):
    from sne_kornia.cli import main

    with pytest.raises(SystemExit):
        main(["synth", "--out", str(tmp_path / "bad"), "--conditions", "snow"])
    assert "'snow'; the conditions are day, sunset, night, fog, rain" in capsys.readouterr().err


def test_default_workers_use_every_cpu_only_for_big_data_sets(tmp_path, monkeypatch):
    seen: list[int] = []
    real = synth_writer._map

    def spy(jobs, workers):
        seen.append(workers)
        return real(jobs, 1)  # the files do not depend on the worker count; keep the test in one process

    monkeypatch.setattr(synth_writer, "_map", spy)
    monkeypatch.setattr(synth_writer, "usable_cpus", lambda: 7)
    generate_dataset(tmp_path / "small", n=2, size=TINY, progress=False)
    monkeypatch.setattr(synth_writer, "PARALLEL_MIN_PIXELS", 2 * TINY[0] * TINY[1])
    generate_dataset(tmp_path / "big", n=2, size=TINY, progress=False)
    generate_dataset(tmp_path / "forced", n=2, size=TINY, workers=3, progress=False)
    assert seen == [1, 7, 3]


def test_usable_cpus():
    import os

    assert 1 <= synth_writer.usable_cpus() <= (os.cpu_count() or 1)
