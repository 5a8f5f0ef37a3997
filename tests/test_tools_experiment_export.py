"""``scripts/experiment_export``: an experiment output's small files (and checkpoints) copied for the repo."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from ros_helpers import REPO

from gn_tools.experiments.export import export
from gn_tools.experiments.plan import reused_checkpoints


def fake_output(root: Path) -> Path:
    """A two-seed output as scripts/experiment leaves it: small files, plots, bags, buffers, checkpoints."""
    out = root / "lc"
    per_seed = {"0": "seed_0", "1": "seed_1"}
    (out).mkdir(parents=True)
    (out / "results.json").write_text(json.dumps({"per_seed": per_seed}))
    (out / "table.md").write_text("| samples |\n")
    (out / "learning_curve.png").write_bytes(b"png")
    for seed, name in per_seed.items():
        seed_dir = out / name
        run = seed_dir / "learn_half_cheetah_gn"
        (run / "model").mkdir(parents=True)
        (run / "bag").mkdir()
        (run / "bag" / "bag_0.mcap").write_bytes(b"x" * 1000)
        (run / "model" / "transitions-000001.gnbuf").write_bytes(b"x" * 1000)
        (run / "model" / "checkpoint.pt").write_bytes(b"weights" + seed.encode())
        policy = seed_dir / "train_half_cheetah_trpo"
        policy.mkdir()
        (policy / "checkpoint.pt").write_bytes(b"policy")
        recorded = {"half_cheetah": {"gn": str(run / "model" / "checkpoint.pt"), "trpo": str(policy / "checkpoint.pt")}}
        (seed_dir / "results.json").write_text(json.dumps({"checkpoints": recorded}))
        (seed_dir / "table.md").write_text("seed table\n")
        (seed_dir / "learning_curve.png").write_bytes(b"png")
    return out


def test_export_copies_the_small_files_and_on_request_the_checkpoints(tmp_path: Path) -> None:
    out = fake_output(tmp_path)
    written = export(out, tmp_path / "small")
    assert sorted(map(str, written)) == [
        "learning_curve.png",
        "results.json",
        "seed_0/learning_curve.png",
        "seed_0/results.json",
        "seed_0/table.md",
        "seed_1/learning_curve.png",
        "seed_1/results.json",
        "seed_1/table.md",
        "table.md",
    ]
    dest = tmp_path / "docs" / "lc"
    written = export(out, dest, checkpoints=True)
    assert Path("seed_1/learn_half_cheetah_gn/model/checkpoint.pt") in written
    assert Path("seed_0/train_half_cheetah_trpo/checkpoint.pt") in written
    assert not list(dest.rglob("*.mcap")) and not list(dest.rglob("*.gnbuf"))
    # the output is gone: --reuse of the exported copy finds the checkpoints where the runs had them
    for path in out.rglob("checkpoint.pt"):
        path.unlink()
    found = reused_checkpoints([dest / "seed_1"])
    assert found == {
        "half_cheetah": {
            "gn": str(dest / "seed_1" / "learn_half_cheetah_gn" / "model" / "checkpoint.pt"),
            "trpo": str(dest / "seed_1" / "train_half_cheetah_trpo" / "checkpoint.pt"),
        }
    }
    assert Path(found["half_cheetah"]["gn"]).read_bytes() == b"weights1"


def test_export_refuses_clearly_and_copies_nothing(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no results.json"):
        export(tmp_path / "nowhere", tmp_path / "dest")
    out = fake_output(tmp_path)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.md").write_text("kept")
    with pytest.raises(ValueError, match="not empty"):
        export(out, tmp_path / "full")
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["notes.md"]
    result = subprocess.run(
        [str(REPO / "scripts" / "experiment_export"), str(tmp_path / "nowhere"), str(tmp_path / "dest")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "no results.json" in result.stderr and not (tmp_path / "dest").exists()


def test_a_stopped_experiment_exports_the_seeds_it_started(tmp_path: Path) -> None:
    """An interrupted output lists every seed but has directories only for those that started."""
    out = fake_output(tmp_path)
    shutil.rmtree(out / "seed_1")
    (out / "results.json").write_text(json.dumps({"status": "interrupted", "per_seed": {"0": "seed_0", "1": "seed_1"}}))
    written = export(out, tmp_path / "partial")
    assert "seed_0/results.json" in map(str, written) and not (tmp_path / "partial" / "seed_1").exists()
    (out / "results.json").write_text(json.dumps({"status": "done", "per_seed": {"0": "seed_0", "1": "seed_1"}}))
    with pytest.raises(ValueError, match="seed_1: listed in"):
        export(out, tmp_path / "finished")
