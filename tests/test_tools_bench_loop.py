"""``scripts/bench_loop``'s figures from a bag: rates per phase, plan times, CPU split, return curve.

An analytic bag (records built by hand) with known rates: 100 random steps at 200 steps/s, then 100
planned steps at 20 steps/s, reward 1 per step; the end-to-end run of the script is a benchmark, not a test.
"""

from __future__ import annotations

import pytest

from gn_tools.analysis.records import BagData, DiagnosticRecord, StateRecord, WeightsRecord
from gn_tools.bench.loop import loop_metrics, parse_args, table

SECOND_NS = 1_000_000_000


def _bag() -> BagData:
    data = BagData()
    data.states.append(StateRecord(t=0, episode=0, step=0, global_step=0, reward=0.0))
    t = 0
    for global_step in range(1, 201):
        t += SECOND_NS // 200 if global_step <= 100 else SECOND_NS // 20
        data.states.append(StateRecord(t=t, episode=0, step=global_step, global_step=global_step, reward=1.0))
        if global_step == 150:  # a repeat of a waiting state is counted once
            data.states.append(StateRecord(t=t + 1, episode=0, step=global_step, global_step=global_step, reward=1.0))
    end = t
    data.weights.append(WeightsRecord(t=SECOND_NS // 2, version=1))
    for second in range(1, 7):
        at = second * SECOND_NS
        mode = "random" if at < SECOND_NS // 2 + SECOND_NS // 200 else "mpc"
        data.diagnostics += [
            DiagnosticRecord(
                at,
                "/gn_mpc",
                "gn_mpc",
                {
                    "mode": mode,
                    "planned_from_step": "101" if mode == "mpc" else "-1",  # the first planned state
                    "plan_ms_p50": str(40 + second),
                    "plan_ms_p99": str(90 + second),
                    "process_cpu_s": str(3.0 * second),
                },
            ),
            DiagnosticRecord(
                at, "/gn_model", "gn_model", {"training_s_total": "2.5", "process_cpu_s": str(1.0 * second)}
            ),
        ]
    assert end > 5 * SECOND_NS
    return data


def test_rates_per_phase_plan_times_cpu_and_curve() -> None:
    metrics = loop_metrics(_bag(), random_steps=100)
    assert metrics["samples"] == 200 and metrics["last_global_step"] == 200 and metrics["planned_from_step"] == 101
    rates = metrics["samples_per_s"]
    assert rates["random"] == pytest.approx(200.0, rel=1e-6)
    assert rates["planned"] == pytest.approx(20.0, rel=1e-6)
    assert metrics["projected_100k_wall_min"] == pytest.approx(100_000 / 20 / 60, rel=1e-3)
    # diagnostics of the planned phase only (from the first planned state on), mode mpc
    assert metrics["plan_ms"] == {"p50_median": 43.5, "p99_max": 96.0, "reports": 6}
    assert metrics["cpu_s"] == {"gn_model": 6.0, "gn_mpc": 18.0}
    assert metrics["retrainings"] == 1 and metrics["training_s_total"] == 2.5
    assert metrics["return_per_1000_steps"] == [{"steps": 1000, "return": 200.0}]
    text = table(metrics)
    assert "planned 20.0" in text and "gn_mpc 18.0 (75 %)" in text


def test_bad_arguments_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--samples", "10", "--random-steps", "10"], ["--train-every", "0"], ["--samples", "1"]):
        with pytest.raises(SystemExit) as exit_info:
            parse_args(argv)
        assert exit_info.value.code == 2
    assert "random-steps" in capsys.readouterr().err


def test_plot_writes_one_png_of_the_curves_and_refuses_bad_arguments(tmp_path, capsys) -> None:  # noqa: ANN001
    import json

    from gn_tools.bench.loop import main

    run = tmp_path / "run" / "bench_loop.json"
    run.parent.mkdir()
    metrics = loop_metrics(_bag(), random_steps=100)
    run.write_text(json.dumps({"random_steps": 100, **metrics}))
    out = tmp_path / "curves.png"
    assert main(["--plot", str(out), f"{run}:first", str(run)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
    for bad in (["--plot", str(out)], ["--plot", str(tmp_path / "curves.svg"), str(run)]):
        with pytest.raises(SystemExit):
            parse_args(bad)
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({**json.loads(run.read_text()), "return_per_1000_steps": []}))
    with pytest.raises(ValueError, match="no return curve"):
        main(["--plot", str(tmp_path / "x.png"), str(empty)])
