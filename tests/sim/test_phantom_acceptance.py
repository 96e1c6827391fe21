"""The acceptance test's wiring (sim/phantom_acceptance.py): the phantom's logger joins the
demo's stack with the simulator's phantom settings, and the comparison with the truth."""

from __future__ import annotations

from pathlib import Path

from tmsbot.services.demo.run import demo_stack
from tmsbot.sim.phantom_acceptance import compare, demo_options


def test_the_logger_joins_the_stack_on_the_phantoms_address(tmp_path: Path):
    options = demo_options("sudden_turns", tmp_path / "run", 60.0, None, "ur3")
    stack = demo_stack(options, 7999)
    by_name = {p.name: p for p in stack.process}
    logger, sim = by_name["phantom"], by_name["sim"]
    host = next(a.split("=", 1)[1] for a in logger.command if a.startswith("host="))
    assert "model=ur3" in logger.command and logger.depends_on == ["router", "sim"]
    assert f"phantom_host={host}" in sim.command and "head_mover=robot" in sim.command
    assert "phantom_model=ur3" in sim.command


def test_the_comparison_says_whether_the_uncertainty_covers_the_difference():
    evaluation = {
        "coil_error": {
            "position": {"rms_mm": 0.62},
            "orientation": {"rms_deg": 0.40},
            "predicted_sigma": {"all": {"rms_mm": 0.01, "rms_deg": 0.01}},
        }
    }
    report = {"coil_error": {"position": {"rms_mm": 0.60}, "orientation": {"rms_deg": 0.45}}}
    row = compare(evaluation, report)
    assert row["position"]["difference_mm"] == 0.02
    assert row["position"]["within_limit"] and row["position"]["covered_2sigma"] is True
    assert row["orientation"]["within_limit"] and row["orientation"]["covered_2sigma"] is False
