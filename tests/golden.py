"""Golden traces of the pipeline's numbers: the estimator and the controller stage on fixed inputs.

``python tests/golden.py`` records them into ``tests/data/pipeline_golden.npz`` with the code as it
is; ``tests/test_pipeline_golden.py`` re-runs the same inputs and requires every output to agree
within 1e-9. The traces were recorded with the plain numpy implementation before the compiled
kernels replaced it, so the test proves the fast path computes what the slow one did. Regenerate
only when the numbers are *meant* to change (an algorithm change), and say so in the commit.

``python tests/golden.py --estimator`` re-records only the estimator's outputs from the stored
inputs (the controller's arrays stay byte for byte); the first time it keeps the outputs it
replaces as ``est_legacy_out_*``: the estimator before issue 20, which
:data:`anycontact.evaluation.estimator_motion.LEGACY` must still reproduce (the "before" column of
``anycontact bench estimator --accuracy`` is that algorithm, not an imitation). ``est_row_out_*``
holds the outputs before the diagonal acceleration torque became the default (the ``"row"`` form
with its gains then), kept by hand when the trace was re-recorded for that change.

Inputs (deterministic):

- estimator: the lock-step emulator commanded along a (1 − cos) joint profile (0.4 rad/s peak on
  every joint, so M, C and g all change) with the scenario ``single_push_link5`` pushing link 5,
  the robot service's velocity filter, the true contact point every 6th cycle (a 30 Hz camera);
- controller: a rigid-plant run with a spring hand pushing link 6, replayed through the control
  stage in every mode, as the controller service builds it (law ``contact``, rotor inertia on).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data" / "pipeline_golden.npz"
PERIOD = 0.005
EST_CYCLES = 900
MODES = {
    "hold": {"mode": "hold"},
    "impedance_natural": {"mode": "impedance"},
    "impedance_modified": {"mode": "impedance", "impedance": {"M_d": [20.0, 3.0, 10.0]}},
    "force_fixed": {"mode": "force"},
    "force_compatible": {"mode": "force", "force": {"compatible": True, "F_norm": 15.0}},
}


def estimator_inputs() -> dict[str, np.ndarray]:
    from anycontact.common.estimation.velocity import VelocityFilter
    from anycontact.common.robot_params import load_robot_params
    from anycontact.evaluation.estimator_motion import enter_position_command_mode
    from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
    from anycontact.hal.sim.lockstep import command_positions

    params = load_robot_params("lwr4")
    emu = LwrEmulator(EmulatorConfig(scenario="single_push_link5", seed=3, period_s=PERIOD), params)
    cmd, req = enter_position_command_mode(emu)
    q0 = emu.measurement.msr_jnt_pos.copy()
    omega = np.full(7, 2.0)
    amp = 0.4 / omega
    t0 = emu.measurement.timestamp
    vf = VelocityFilter(PERIOD, 40.0)
    rows = {k: [] for k in ("t", "stamp", "q", "qd", "tau", "point_link", "point_valid", "link")}
    for k in range(EST_CYCLES):
        m = command_positions(emu, cmd, req, q0 + amp * (1.0 - np.cos(omega * (emu.time + PERIOD - t0))))
        q = m.msr_jnt_pos.copy()
        rows["t"].append(m.timestamp)
        rows["stamp"].append(round(m.timestamp * 1e9))
        rows["q"].append(q)
        rows["qd"].append(vf.update(q).copy())
        rows["tau"].append(m.msr_jnt_trq.copy())
        gt = emu.ground_truth()
        report = k % 6 == 0
        rows["point_valid"].append(report)
        rows["link"].append(gt.contacts[0].link if (report and gt.contacts) else 0)
        rows["point_link"].append(np.asarray(gt.contacts[0].point_link) if (report and gt.contacts) else np.zeros(3))
    return {k: np.asarray(v) for k, v in rows.items()}


def run_estimator(inp: dict[str, np.ndarray], config=None) -> dict[str, np.ndarray]:
    from anycontact.common.estimation.estimator import ContactEstimator, ContactPoint
    from anycontact.common.robot_params import load_robot_params

    est = ContactEstimator(load_robot_params("lwr4"), config, period_s=PERIOD)
    out = {k: [] for k in ("r", "detected", "ratio", "isolated", "threshold", "status", "force", "rank",
                           "sigma", "projector", "fit_error", "link_consistent", "fit_consistent")}
    for k in range(len(inp["t"])):
        if inp["point_valid"][k]:
            link = int(inp["link"][k])
            est.set_contact_points([ContactPoint(link, inp["point_link"][k], int(inp["stamp"][k]))] if link else [])
        e = est.step(float(inp["t"][k]), int(inp["stamp"][k]), inp["q"][k], inp["qd"][k], inp["tau"][k])
        out["r"].append(e.r.copy())
        out["detected"].append(e.detected)
        out["ratio"].append(e.detection_ratio)
        out["isolated"].append(e.isolated_link)
        out["threshold"].append(e.threshold_on.copy())
        out["status"].append(int(e.point_status))
        out["force"].append(e.force[0].copy())
        out["rank"].append(e.rank)
        out["sigma"].append(e.sigma[:3].copy())
        V = e.basis[:3, : e.rank]
        out["projector"].append(V @ V.T)
        out["fit_error"].append(e.fit_error_norm)
        out["link_consistent"].append(e.link_consistent)
        out["fit_consistent"].append(e.fit_consistent)
    return {k: np.asarray(v) for k, v in out.items()}


def controller_inputs() -> dict[str, np.ndarray]:
    from anycontact.common.control.gains import ControllerConfig
    from anycontact.common.robot_params import load_robot_params
    from anycontact.experiments.hand import SpringHand
    from anycontact.experiments.inprocess import run_rigid

    params = load_robot_params("lwr4")
    push = ((0.0, 0.0), (0.3, 0.02), (1e3, 0.02))
    hand = SpringHand(0.5, 2.5, 6, (0.0, -0.08, 0.0), (0.0, 1.0, 0.0), push)
    rec = run_rigid(params, params.home_q, ControllerConfig(mode="force"), [hand], 3.0, period_s=PERIOD)
    return {"t": rec.t, "q": rec.q, "qd": rec.qd, "detected": rec.detected, "link": rec.true_link,
            "F": rec.F_true}


def run_controller(inp: dict[str, np.ndarray], mode: str) -> dict[str, np.ndarray]:
    from anycontact.common.control.law import ControlInput, make_law
    from anycontact.common.control.safety import SafetyConfig
    from anycontact.common.control.stage import ControlStage
    from anycontact.common.robot_params import load_robot_params

    params = load_robot_params("lwr4")
    law = make_law("contact", MODES[mode], params, PERIOD)
    stage = ControlStage(params, law, PERIOD, SafetyConfig())
    c = ControlInput(n=params.n)
    out = {k: [] for k in ("tau", "x_d", "F_d", "x_c")}
    for k in range(len(inp["t"])):
        c.t = float(inp["t"][k])
        c.q[:] = inp["q"][k]
        c.qd[:] = inp["qd"][k]
        c.detected = bool(inp["detected"][k])
        c.link = int(inp["link"][k]) if c.detected else 0
        c.p_link[:] = (0.0, -0.08, 0.0)
        c.F_hat[:] = inp["F"][k]
        out["tau"].append(stage.step(c).copy())
        out["x_d"].append(law.ctrl.x_d.copy())
        out["F_d"].append(law.ctrl.F_d.copy())
        out["x_c"].append(law.ctrl.ck.x.copy())
    return {k: np.asarray(v) for k, v in out.items()}


def record() -> Path:
    est_in, ctrl_in = estimator_inputs(), controller_inputs()
    arrays = {f"est_in_{k}": v for k, v in est_in.items()}
    arrays.update({f"est_out_{k}": v for k, v in run_estimator(est_in).items()})
    arrays.update({f"ctrl_in_{k}": v for k, v in ctrl_in.items()})
    for mode in MODES:
        arrays.update({f"ctrl_{mode}_{k}": v for k, v in run_controller(ctrl_in, mode).items()})
    DATA.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(DATA, **arrays)
    return DATA


def record_estimator() -> Path:
    """Re-record the estimator's outputs from the stored inputs; everything else stays as stored."""
    with np.load(DATA) as z:
        arrays = {k: z[k] for k in z.files}
    if not any(k.startswith("est_legacy_out_") for k in arrays):
        arrays.update({f"est_legacy_out_{k[len('est_out_'):]}": v for k, v in arrays.items()
                       if k.startswith("est_out_")})
    est_in = {k[len("est_in_"):]: v for k, v in arrays.items() if k.startswith("est_in_")}
    arrays.update({f"est_out_{k}": v for k, v in run_estimator(est_in).items()})
    np.savez_compressed(DATA, **arrays)
    return DATA


if __name__ == "__main__":
    import sys

    print(f"wrote {record_estimator() if '--estimator' in sys.argv[1:] else record()}")
