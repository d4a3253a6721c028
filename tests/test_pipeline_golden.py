"""The pipeline's numbers stay those of the recorded golden traces (tests/golden.py): the estimator
and every controller mode within 1e-9 of what the plain numpy implementation computed."""

from __future__ import annotations

import golden
import numpy as np
import pytest

TOL = 1e-9


@pytest.fixture(scope="module")
def data() -> dict[str, np.ndarray]:
    with np.load(golden.DATA) as z:
        return {k: z[k] for k in z.files}


def _inputs(data: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}


def test_estimator_matches_the_golden_trace(data) -> None:
    want = _inputs(data, "est_out_")
    got = golden.run_estimator(_inputs(data, "est_in_"))
    assert want["detected"].any() and (~want["detected"]).any(), "the trace must contain a contact and free motion"
    assert (want["rank"] == 3).any()
    for key in ("detected", "isolated", "status", "rank", "link_consistent", "fit_consistent"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    for key in ("r", "ratio", "threshold", "force", "sigma", "projector", "fit_error"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=TOL, err_msg=key)


def test_the_legacy_configuration_is_the_estimator_before_issue_20(data) -> None:
    """The "before" column of the accuracy table: LEGACY computes what the estimator computed
    before issue 20 (its outputs, kept when the trace was re-recorded). σ only where a point was
    used: the old code left the last point's σ standing without one (now zeros)."""
    from anycontact.evaluation.estimator_motion import LEGACY

    want = _inputs(data, "est_legacy_out_")
    got = golden.run_estimator(_inputs(data, "est_in_"), LEGACY)
    for key in ("detected", "isolated", "status", "rank", "link_consistent", "fit_consistent"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    for key in ("r", "ratio", "threshold", "force", "projector", "fit_error"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=TOL, err_msg=key)
    ok = want["status"] == 0
    np.testing.assert_allclose(got["sigma"][ok], want["sigma"][ok], rtol=0, atol=TOL)


def test_the_row_form_is_the_estimator_before_the_diagonal_acceleration_torque(data) -> None:
    """``acceleration_torque = "row"`` with the gains it had then computes what the estimator
    computed before the diagonal form became the default (its outputs, kept as ``est_row_out_*``
    when the trace was re-recorded for that change), with the per-joint onset test of then."""
    from anycontact.common.estimation.detection import DetectionConfig
    from anycontact.common.estimation.estimator import EstimatorConfig

    row = EstimatorConfig(acceleration_torque="row", acceleration_torque_gain=(0.02, 0.022, 0.0, 0.01, 0.0, 0.0, 0.0),
                          # the detector of then
                          detection=DetectionConfig(onset_excess_norm=False, release_reanchor=False,
                                                    release_to_onset_level=False))
    want = _inputs(data, "est_row_out_")
    got = golden.run_estimator(_inputs(data, "est_in_"), row)
    for key in ("detected", "isolated", "status", "rank", "link_consistent", "fit_consistent"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    for key in ("r", "ratio", "threshold", "force", "sigma", "projector", "fit_error"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=TOL, err_msg=key)
    assert np.abs(got["r"] - _inputs(data, "est_out_")["r"]).max() > 1e-6, "the two forms must differ on this trace"


@pytest.mark.parametrize("mode", list(golden.MODES))
def test_controller_matches_the_golden_trace(data, mode: str) -> None:
    want = _inputs(data, f"ctrl_{mode}_")
    got = golden.run_controller(_inputs(data, "ctrl_in_"), mode)
    assert np.abs(want["tau"]).max() > 0.1, "the trace must command something"
    for key in ("tau", "x_d", "F_d", "x_c"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=TOL, err_msg=key)
