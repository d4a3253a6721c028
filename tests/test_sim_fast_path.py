"""The emulator's compiled integrator against the reference (MuJoCo stepped from Python).

The compiled integrator (hal/sim/period_kernel.py) writes out MuJoCo's ``implicitfast`` step for
the emulator's model; the reference integrator is the original Python loop around ``mj_step``
(``EmulatorConfig(integrator="reference")``). Checked here: its rigid-body terms against Pinocchio,
one physics step against ``mj_step``, and whole runs of both integrators against each other.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from anycontact.common.array_table import AddressTable
from anycontact.common.lwr_model import LwrModel
from anycontact.hal.interface import CARTESIAN_IMPEDANCE_FLAGS, Command, FriState, Strategy
from anycontact.hal.krl_channel import MODE_COMMAND, KrlRequester
from anycontact.hal.sim import period_kernel as pk
from anycontact.hal.sim import rigid_body as rb
from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
from anycontact.hal.sim.lockstep import ImpedanceHold


def test_compiled_rigid_body_terms_equal_pinocchio(params):
    scale = np.array([1.05, 0.95, 1.04, 0.96, 1.05, 0.95, 1.03])
    pp = params.with_mass_scale(scale)
    chain = rb.chain_constants(params, pp)
    phys, nom = LwrModel(pp), LwrModel(params)
    rng = np.random.default_rng(0)
    n = params.n
    R, o, w, c = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    Iw, M, work, b, g = np.zeros((n, 3, 3)), np.zeros((n, n)), np.zeros((n + 1, 16)), np.zeros(n), np.zeros(n)
    pose, J = np.zeros((3, 4)), np.zeros((6, n))
    for _ in range(5):
        q, qd = rng.uniform(-2.0, 2.0, n), rng.normal(0.0, 1.0, n)
        rb.forward_kinematics(chain, q, R, o, w, c)
        rb.world_inertias(chain, R, Iw)
        rb.mass_matrix(chain, rb.C_MASS_PHYS, o, w, c, Iw, M, work)
        rb.bias_forces(chain, rb.C_MASS_PHYS, params.gravity, o, w, c, Iw, qd, b, work)
        rb.gravity_torques(chain, rb.C_MASS_NOM, params.gravity, o, w, c, g)
        rb.flange_jacobian(R, o, w, params.flange_z_offset, pose, J)
        np.testing.assert_allclose(M, phys.mass_matrix(q), atol=1e-12)
        np.testing.assert_allclose(b, pin.rnea(phys.model, phys.data, q, qd, np.zeros(n)), atol=1e-11)
        np.testing.assert_allclose(g, nom.gravity(q), atol=1e-11)
        nom.update(q, qd)
        Jp = pin.getFrameJacobian(nom.model, nom.data, nom.flange_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(J, Jp, atol=1e-12)
        np.testing.assert_allclose(pose[:, 3], nom.data.oMf[nom.flange_id].translation, atol=1e-12)
        # and a solve with the compiled Cholesky
        x = np.zeros(n)
        rb.cholesky_solve(M.copy(), b, x)
        np.testing.assert_allclose(phys.mass_matrix(q) @ x, b, atol=1e-9)


def test_coriolis_transpose_qd_equals_pinocchio(params):
    """The measurement's O(n) Cᵀ q̇ (∂T/∂q) is Pinocchio's Christoffel-consistent C transposed times q̇."""
    chain, nom, n = rb.chain_constants(params, params), LwrModel(params), params.n
    R, o, w, c = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    Iw, work, out = np.zeros((n, 3, 3)), np.zeros((n + 1, 16)), np.zeros(n)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, qd = rng.uniform(-2.0, 2.0, n), rng.normal(0.0, 1.0, n)
        rb.forward_kinematics(chain, q, R, o, w, c)
        rb.world_inertias(chain, R, Iw)
        rb.coriolis_transpose_qd(chain, rb.C_MASS_NOM, o, w, c, Iw, qd, out, work)
        want = pin.computeCoriolisMatrix(nom.model, nom.data, q, qd).T @ qd
        assert np.abs(want).max() > 0.1
        np.testing.assert_allclose(out, want, atol=1e-12)


@pytest.mark.parametrize("brake", [False, True])
def test_one_physics_step_equals_mj_step(params, brake):
    """Random states (sliding and sticking rotors, pushed links): the compiled step = mj_step to round-off."""
    emu = LwrEmulator(EmulatorConfig(mass_mismatch_std=0.05, seed=3), params)
    it, arm = emu.integrator, emu.arm
    m, d = arm.model, arm.data
    arm.set_brake(brake)
    rng = np.random.default_rng(1)
    ws = it.ws
    for trial in range(6):
        d.qpos[:7] = params.home_q + rng.normal(0.0, 0.3, 7)
        d.qpos[7:] = d.qpos[:7] + rng.normal(0.0, 2e-3, 7)
        d.qvel[:] = rng.normal(0.0, 0.5 if trial % 2 else 1e-5, 14)  # sliding / sticking rotors
        d.qfrc_applied[7:] = rng.normal(0.0, 8.0, 7)
        d.xfrc_applied[:] = 0.0
        d.xfrc_applied[arm.link_body_ids[4]] = rng.normal(0.0, 5.0, 6)
        q0, v0 = d.qpos.copy(), d.qvel.copy()
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d)
        q_mj, v_mj = d.qpos.copy(), d.qvel.copy()
        d.qpos[:], d.qvel[:] = q0, v0
        rb.forward_kinematics(it.chain, d.qpos[:7], ws.R, ws.o, ws.w, ws.c)
        pk.physics_step(it.chain, it.rot, it.sc, it.flags, it.frictionloss, d.qpos, d.qvel, it.qpos_prev,
                        it.qvel_prev, it.tau_m, d.xfrc_applied, arm.clamp_q,
                        (ws.R, ws.o, ws.w, ws.c, ws.M, ws.work, ws.Iw), ws.vec)  # fmt: skip
        assert np.abs(v_mj - v0).max() > 1e-3  # the step does something
        np.testing.assert_allclose(d.qvel, v_mj, rtol=0, atol=1e-10)
        np.testing.assert_allclose(d.qpos, q_mj, rtol=0, atol=1e-13)


def _impedance_run(integrator: str, seconds: float, scenario: str) -> dict[str, np.ndarray]:
    emu = LwrEmulator(EmulatorConfig(scenario=scenario, integrator=integrator, mass_mismatch_std=0.03, seed=4))
    hold = ImpedanceHold()
    m = emu.measurement
    out: dict[str, list] = {"q": [], "tau_J": [], "msr_trq": [], "state": [], "force": [], "est": []}
    for _ in range(round(seconds / emu.period)):
        m = emu.step(hold.answer(m), 2e-4)
        out["q"].append(emu.arm.q.copy())
        out["tau_J"].append(emu.arm.tau_J.copy())
        out["msr_trq"].append(m.msr_jnt_trq.copy())
        out["est"].append(m.est_ext_jnt_trq.copy())
        out["state"].append(int(m.state))
        out["force"].append(sum(float(np.linalg.norm(a.force_world)) for a in emu.human.active))
    return {k: np.asarray(v) for k, v in out.items()}


def test_fast_path_matches_the_reference_over_10s_with_pushes():
    """The issue's check: 10 s in joint impedance with the paper's pushes (mass mismatch on): joint
    positions within 1e-6 rad and joint torques within 0.01 Nm of the reference at every period."""
    fast = _impedance_run("compiled", 10.0, "paper_impedance_pushes")
    ref = _impedance_run("reference", 10.0, "paper_impedance_pushes")
    # the run is not trivial: command mode, pushes of > 10 N, the arm moved
    assert (ref["state"] == FriState.CMD).mean() > 0.9 and np.array_equal(fast["state"], ref["state"])
    assert ref["force"].max() > 10.0 and np.ptp(ref["q"], axis=0).max() > 0.01
    dq = np.abs(fast["q"] - ref["q"]).max()
    dtau = max(np.abs(fast["tau_J"] - ref["tau_J"]).max(), np.abs(fast["msr_trq"] - ref["msr_trq"]).max())
    assert dq < 1e-6, f"max |q_fast - q_ref| = {dq:.2e} rad"
    assert dtau < 0.01, f"max |tau_fast - tau_ref| = {dtau:.2e} Nm"
    assert np.abs(fast["est"] - ref["est"]).max() < 0.01


def test_fast_path_matches_the_reference_in_cartesian_impedance(params):
    """Strategy 20 (the Cartesian law at every tick) through both integrators, with an added TCP force."""
    runs = []
    for integrator in ("compiled", "reference"):
        emu = LwrEmulator(EmulatorConfig(integrator=integrator, seed=2), params)
        req = KrlRequester()
        req.request(MODE_COMMAND, int(Strategy.CARTESIAN_IMPEDANCE))
        cmd = Command()
        cmd.flags = CARTESIAN_IMPEDANCE_FLAGS
        cmd.cart_stiffness[:] = [1500.0, 1500.0, 1500.0, 150.0, 150.0, 150.0]
        cmd.cart_damping[:] = 0.7
        m, qs = emu.measurement, []
        for k in range(round(1.5 / emu.period)):
            m.mirrored_cart_pos(cmd.cart_pos)
            cmd.add_tcp_ft[:] = [8.0, -5.0, 4.0, 0.3, 0.0, 0.0] if m.state == FriState.CMD else 0.0
            req.stamp(cmd.krl.int)
            cmd.send_seq = k + 1
            m = emu.step(cmd, 2e-4)
            qs.append(emu.arm.q.copy())
        assert m.state == FriState.CMD, emu.last_stop_reason
        runs.append(np.array(qs))
    assert np.ptp(runs[1], axis=0).max() > 1e-3  # the force moved the arm
    assert np.abs(runs[0] - runs[1]).max() < 1e-6


def test_integrator_is_a_validated_config_switch():
    assert EmulatorConfig.from_dict({"integrator": "reference"}).integrator == "reference"
    with pytest.raises(ValueError, match="integrator"):
        EmulatorConfig.from_dict({"integrator": "fast-ish"})


def test_address_tables_point_at_the_live_arrays():
    """The per-period kernels read their arrays through address tables built once (run_period_at,
    period_end_at): after resets, a clamp, a brake stop and its acknowledgement, a scenario change and
    command mode, every table entry must still be the array its owner holds (an owner that rebinds one
    would leave the kernel writing into the old array)."""
    emu = LwrEmulator(EmulatorConfig(scenario="paper_impedance_pushes", seed=2))
    hold = ImpedanceHold()
    m = emu.measurement
    for _ in range(500):  # a push from 2 s on: the tables of 0 and 1 contacts
        m = emu.step(hold.answer(m), 2e-4)
    emu.clamp_links(True)
    emu.step(None, None)
    emu.clamp_links(False)
    emu._brake_stop(0, "test")
    emu.step(None, None)
    emu.acknowledge_errors()
    emu.set_scenario(None)
    emu.reset()
    emu.step(None, None)
    it, b = emu.integrator, emu.builder
    built = [nc for nc, t in enumerate(it._tables) if t is not None]
    assert built == [0, 1]
    for nc in built:  # the addresses and shapes of what the owners hold now (hc, hout: fresh slices)
        now = AddressTable(it._run_period_args(nc), pk.PERIOD_LAYOUT).table
        assert np.array_equal(now, it._tables[nc].table)
    assert b._table.stale(_measurement_arrays(emu)) == []


def _measurement_arrays(emu: LwrEmulator) -> tuple:
    """The arrays of period_end_kernel in the order of krc_measurement.END_ARRAYS but the last (scalars)."""
    b, arm, sp = emu.builder, emu.arm, emu.setpoints
    return (b._consts, b._scratch, sp.cmd_jnt_pos, sp.offset, b.chain, arm.q, arm.qd, arm.tau_J, b._bank,
            sp.cmd_jnt_pos, arm.tau_m_applied, b.temperature, b.model.M, b.model.g, emu._m_diag,
            *b.residual.kernel_arrays())  # fmt: skip


def _argument_calls(emu: LwrEmulator, patch: pytest.MonkeyPatch) -> list[str]:
    """Replace the table calls by the kernels they wrap, with every array passed as an argument; the
    returned list gets the name of each replaced call made."""
    from anycontact.hal.sim import krc_measurement as km

    it, b = emu.integrator, emu.builder
    calls: list[str] = []

    def run_period_at(tab, t0, n_ticks, law, braked, clamped, contact):
        calls.append("run_period")
        nc = next(k for k, t in enumerate(it._tables) if t is not None and t.table is tab)
        pk.run_period(t0, n_ticks, law, braked, clamped, contact, *it._run_period_args(nc))

    def period_end_at(tab, check, row, t, cart, krl_int, krl_real, floats):
        calls.append("period_end")
        a = _measurement_arrays(emu)
        p = b.params
        return km.period_end_kernel(check, *a[:4], cart, krl_int, krl_real, a[4], p.gravity, p.flange_z_offset,
                                    *a[5:9], row, b.enc_noise, b.enc_res, b.trq_noise, a[9], a[10],
                                    p.temperature_ambient, b.period, a[11], floats, *a[12:15], t, *a[15:])  # fmt: skip

    patch.setattr(pk, "run_period_at", run_period_at)
    patch.setattr(km, "period_end_at", period_end_at)
    # the step-by-step path (the compiled command period calls the table kernels inside numba)
    patch.setattr(emu, "_compiled_period", False)
    return calls


def test_table_calls_equal_the_argument_calls(monkeypatch):
    """run_period_at and period_end_at (arrays read from address tables) give bit for bit what
    run_period and period_end_kernel give with the arrays as arguments, over 3 s with a push."""
    runs = []
    for tables in (True, False):
        emu = LwrEmulator(EmulatorConfig(scenario="paper_impedance_pushes", seed=5, encoder_noise_std=1e-5))
        calls = [] if tables else _argument_calls(emu, monkeypatch)
        hold = ImpedanceHold()
        m = emu.measurement
        out = []
        for _ in range(600):  # the first push starts at 2 s
            m = emu.step(hold.answer(m), 2e-4)
            out.append(np.concatenate([m.floats, emu.arm.data.qpos, emu.arm.data.qvel]))
        runs.append(np.array(out))
        assert emu.integrator._tables[1] is not None  # the push was on
        assert tables or (calls.count("run_period"), calls.count("period_end")) == (600, 600)
    assert np.abs(runs[0][-1, :7] - runs[0][0, :7]).max() > 1e-3  # something moved
    assert np.array_equal(runs[0], runs[1])


@pytest.mark.parametrize("loop_hz", [None, 2000.0])
def test_compiled_period_leaves_mujocos_link_kinematics_in_mj_data(loop_hz):
    """After every compiled period mj_data's link-body xmat/xpos (written by run_period, no mj_kinematics
    call) are what mj_kinematics gives at the last physics step's start, as after mj_step; over a push."""
    emu = LwrEmulator(EmulatorConfig(scenario="paper_impedance_pushes", seed=2, torque_loop_hz=loop_hz))
    arm, it = emu.arm, emu.integrator
    ids = arm.link_body_ids
    ref = mujoco.MjData(arm.model)
    hold = ImpedanceHold()
    m = emu.measurement
    worst = 0.0
    for k in range(480):  # the first push starts at 2 s
        m = emu.step(hold.answer(m), 2e-4)
        if k % 4 == 0 or k > 400:
            ref.qpos[:] = it.qpos_prev
            mujoco.mj_kinematics(arm.model, ref)
            worst = max(worst, np.abs(arm.data.xmat[ids] - ref.xmat[ids]).max(),
                        np.abs(arm.data.xpos[ids] - ref.xpos[ids]).max())
    assert emu.human.active and m.state == FriState.CMD
    assert np.abs(it.qpos_prev - arm.data.qpos).max() > 0.0  # qpos holds the period's end, not the step's start
    assert worst < 1e-13
