"""scripts/bench_model end to end on a tiny budget (report structure, table, JSON file)."""

from __future__ import annotations

import json
import math

import numpy as np

from gn_tools.bench.model import error_scales, evaluate, main
from gn_tools.collect import collect_transitions


def test_tiny_benchmark_writes_a_complete_report(tmp_path, capsys) -> None:
    out = tmp_path / "bench.json"
    arguments = [
        "--train-transitions", "400", "--test-transitions", "200", "--finetune-transitions", "200",
        "--episode-steps", "100", "--epochs", "1", "--finetune-epochs", "1", "--presets", "gn_best,mlp",
        "--horizon", "5", "--out", str(out),
    ]  # fmt: skip
    assert main(arguments) == 0
    report = json.loads(out.read_text())
    assert set(report["results"]) == {"zero_change", "gn_best", "mlp"}
    entry = report["results"]["gn_best"]
    for test in ("healthy", "cripple", "blocks"):
        for horizon in ("one_step", "5_step"):
            assert math.isfinite(entry["zero_shot"][test][horizon]["norm"])
    assert set(entry["fine_tuned"]) == {"cripple", "blocks"}
    assert entry["parameters"] > 0 and entry["inference_ms_1000"]["median"] > 0
    assert entry["train"]["transitions_per_second"] > 0
    printed = capsys.readouterr().out
    assert "gn_best" in printed and "zero-change" in printed and str(out) in printed


def test_zero_change_baseline_scores_about_one_on_its_own_scale() -> None:
    data = collect_transitions("half_cheetah", 600, seed=3, episode_steps=100, policy="random")
    scales = error_scales(data, 5)
    baseline = evaluate(None, data, scales)
    # No change misses the whole change: MSE = variance + mean^2 >= variance, close for small means.
    assert 0.95 < baseline["one_step"]["norm"] < 1.5
    assert np.isclose(baseline["one_step"]["rmse"], np.sqrt(np.mean(np.square(data.deltas))))


def test_seeds_make_one_resumable_report_and_a_mean_sd_table(tmp_path, capsys) -> None:
    out = tmp_path / "seeds.json"
    arguments = [
        "--train-transitions", "300", "--test-transitions", "200", "--finetune-transitions", "200",
        "--episode-steps", "100", "--epochs", "1", "--finetune-epochs", "1", "--presets", "gn_fast,mlp",
        "--horizon", "5", "--faults", "cripple", "--no-bfloat16", "--out", str(out), "--seeds", "4,5",
    ]  # fmt: skip
    assert main(arguments) == 0
    report = json.loads(out.read_text())
    assert sorted(report["seeds"]) == ["4", "5"] and report["seeds"]["5"]["settings"]["seed"] == 5
    errors = [report["seeds"][s]["results"]["mlp"]["zero_shot"]["healthy"]["one_step"]["norm"] for s in ("4", "5")]
    printed = capsys.readouterr().out
    mean, sd = np.mean(errors), np.std(errors, ddof=1)
    assert f"{mean:.3f} ± {sd:.3f}" in printed and "| cripple 0-shot | cripple tuned |" in printed
    # Rerun: both seeds are there, nothing is trained again; other settings are refused.
    before = out.read_text()
    assert main(arguments) == 0 and out.read_text() == before
    assert "already in" in capsys.readouterr().out
    assert main([*arguments[:-4], "--horizon", "6", "--out", str(out), "--seeds", "4"]) == 2


def test_table_merges_reports_of_other_presets_and_compares_paired(tmp_path, capsys) -> None:
    common = [
        "--train-transitions", "300", "--test-transitions", "200", "--finetune-transitions", "200",
        "--episode-steps", "100", "--epochs", "1", "--finetune-epochs", "1", "--horizon", "5",
        "--faults", "cripple", "--no-bfloat16", "--seeds", "4,5",
    ]  # fmt: skip
    first, second, other = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    assert main([*common, "--presets", "mlp", "--out", str(first)]) == 0
    assert main([*common, "--presets", "gn_fast", "--out", str(second)]) == 0
    capsys.readouterr()
    assert main(["--table", f"{first},{second}", "--versus", "mlp"]) == 0
    printed = capsys.readouterr().out
    assert "| gn_fast |" in printed and "| mlp |" in printed and "relative to mlp on the same data" in printed
    a, b = json.loads(first.read_text())["seeds"], json.loads(second.read_text())["seeds"]
    log_ratios = [
        np.log(b[s]["results"]["gn_fast"]["zero_shot"]["healthy"]["5_step"]["norm"]
               / a[s]["results"]["mlp"]["zero_shot"]["healthy"]["5_step"]["norm"])
        for s in ("4", "5")
    ]  # fmt: skip
    wins = sum(value < 0 for value in log_ratios)
    healthy_cell = printed.split("| gn_fast |")[-1].split("|")[0]
    assert f"{100 * np.expm1(np.mean(log_ratios)):+.0f} %" in healthy_cell and f" {wins}/2" in healthy_cell
    # other data settings are refused, and so is an unknown reference
    assert main([*common[:-3], "--horizon", "6", "--no-bfloat16", "--seeds", "4", "--presets", "mlp", "--out",
                 str(other)]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["--table", f"{first},{other}"]) == 2
    assert "seed 4: other settings" in capsys.readouterr().err  # the seed both have, another horizon
    assert main(["--table", f"{first},{second}", "--versus", "mlp_tuned"]) == 2
    assert "reference preset 'mlp_tuned'" in capsys.readouterr().err
