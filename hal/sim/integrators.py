"""How the emulator advances its arm over one FRI period: two interchangeable integrators.

Both take the period's targets from :class:`anycontact.hal.sim.torque_loop.KrcTorqueControl`, apply
the virtual human's forces at ``human_rate_hz`` and leave the MuJoCo state of
:class:`anycontact.hal.sim.physics.ElasticArm` (``qpos``, ``qvel``, ``qfrc_applied``, ``xfrc_applied``
and the link bodies' kinematics in ``mj_data``) as the period's end, so everything that reads the arm —
measurement, ground truth, the human's geometry, a depth camera — cannot tell them apart:

* :class:`ReferenceIntegrator` (``EmulatorConfig.integrator = "reference"``): the original
  implementation, a Python loop over the torque-loop ticks calling the torque loop
  (:meth:`KrcTorqueControl.tick`), the human (:meth:`VirtualHuman.apply`) and ``mujoco.mj_step``;
  about 1 ms of CPU per 5 ms period here. Kept as the yardstick of the fast path.
* :class:`CompiledIntegrator` (default, ``"compiled"``): :func:`anycontact.hal.sim.period_kernel.run_period`,
  the same equations in one numba call per period (about 20x cheaper). The MuJoCo model still
  defines the arm: its rotor inertias and friction-constraint constants are read from it.
  Agreement with the reference: tests/test_sim_fast_path.py. Of ``mj_data``'s kinematics it keeps
  what the emulator reads, the link bodies' ``xmat``/``xpos`` (written by run_period, equal to
  ``mj_kinematics``' to ~1e-15), and calls no ``mj_kinematics`` per period (~20 µs right after a
  real-time sleep): the other kinematic fields (rotor and mocap bodies, ``xquat``, ``xipos``, geoms,
  sites) stay as of the last :meth:`ElasticArm.set_state`; call ``mujoco.mj_kinematics`` on a copy
  of the state to read those (as the ground truth and the depth camera do with their own ``MjData``).
"""

from __future__ import annotations

import operator
from typing import Protocol

import mujoco
import numpy as np

from anycontact.common.array_table import AddressTable
from anycontact.hal.sim import period_kernel as pk
from anycontact.hal.sim import rigid_body as rb
from anycontact.hal.sim.human import VirtualHuman
from anycontact.hal.sim.physics import ElasticArm
from anycontact.hal.sim.torque_loop import KrcTorqueControl

INTEGRATORS = ("compiled", "reference")
#: most simultaneous contacts of the virtual human the compiled integrator takes
MAX_CONTACTS = 16


class PeriodIntegrator(Protocol):
    def reset(self) -> None:
        """The arm's state was set anew (``ElasticArm.set_state``)."""

    def integrate(self, t0: float, n_ticks: int) -> None:
        """Advance one period of ``n_ticks`` torque-loop ticks from KRC time ``t0`` [s]."""


class ReferenceIntegrator:
    """The per-tick Python loop around ``mj_step`` (module docstring)."""

    def __init__(self, arm: ElasticArm, controller: KrcTorqueControl, human: VirtualHuman, decimation: int,
                 human_decimation: int) -> None:  # fmt: skip
        self.arm, self.controller, self.human = arm, controller, human
        self.decimation, self.human_decimation = decimation, human_decimation

    def reset(self) -> None:
        pass

    def integrate(self, t0: float, n_ticks: int) -> None:
        """Controller + torque loop every ``decimation`` physics steps, the human's contact forces at
        ``human_rate_hz`` (1 kHz: a spring hand of 2000 N/m on a link of ~1 kg has ω ≈ 45 rad/s, so
        a 1 ms hold is ~4 % of a radian per update; the contact point moves µm in 1 ms), MuJoCo."""
        arm, ctrl, human = self.arm, self.controller, self.human
        dec, hd = self.decimation, self.human_decimation
        dt = arm.dt * dec
        had_contact = bool(human.active)
        for s in range(n_ticks):
            ctrl.tick(s)
            if had_contact and s % hd == 0:
                human.apply(t0 + s * dt)
            arm.step(dec)
        arm.update_tau_J()


class CompiledIntegrator:
    """:func:`~anycontact.hal.sim.period_kernel.run_period` on the arm's MuJoCo state (module docstring)."""

    def __init__(self, arm: ElasticArm, controller: KrcTorqueControl, human: VirtualHuman, decimation: int,
                 human_decimation: int) -> None:  # fmt: skip
        self.arm, self.controller, self.human = arm, controller, human
        p, pp = arm.params, arm.params_physics
        n = p.n
        self.n = n
        m, d = arm.model, arm.data
        self.chain = rb.chain_constants(p, pp, m, arm.link_body_ids)  # the physics: MuJoCo's compiled model
        self.chain_nom = rb.chain_constants(p, p)  # the KRC's nominal model
        self.rot = np.zeros((n, pk.ROT_COLS))
        self.rot[:, pk.RT_K] = arm.K  # the torque loop's (the KRC's) values
        self.rot[:, pk.RT_D] = arm.D
        self.rot[:, pk.RT_KPHYS] = m.tendon_stiffness[:n]  # the physics' (MuJoCo's compiled) values
        self.rot[:, pk.RT_DPHYS] = m.tendon_damping[:n]
        self.rot[:, pk.RT_VISC] = m.dof_damping[n : 2 * n]
        self.rot[:, pk.RT_BOBS] = arm.B
        r_fric, aref, m_rotor = self._friction_constants(arm)
        self.rot[:, pk.RT_MR] = m_rotor
        self.rot[:, pk.RT_RFRIC] = r_fric
        self.sc = np.zeros(pk.SC_SIZE)
        self.sc[pk.SC_A] = controller.a
        self.sc[pk.SC_KT] = arm.K_T
        self.sc[pk.SC_KS] = arm.K_S
        self.sc[pk.SC_L] = arm.observer_gain
        self.sc[pk.SC_GRAV] = p.gravity
        self.sc[pk.SC_DT] = arm.dt
        self.sc[pk.SC_TICK] = arm.dt * decimation
        self.sc[pk.SC_AREF] = aref
        self.sc[pk.SC_FLANGE] = p.flange_z_offset
        self.flags = np.zeros(pk.FL_SIZE, dtype=np.int64)
        self.flags[pk.FL_DEC] = decimation
        self.flags[pk.FL_HUMAN_DEC] = human_decimation
        self.flags[pk.FL_BODY0] = arm.link_body_ids[0]
        if arm.link_body_ids != list(range(arm.link_body_ids[0], arm.link_body_ids[0] + n)):
            raise ValueError("CompiledIntegrator: the link bodies must be numbered consecutively")
        # live views into MuJoCo's model and data
        self.frictionloss = m.dof_frictionloss[n : 2 * n]
        self.qpos, self.qvel = d.qpos, d.qvel
        self.tau_m = d.qfrc_applied[n : 2 * n]
        self.xfrc = d.xfrc_applied
        self.qpos_prev = np.zeros(2 * n)
        self.qvel_prev = np.zeros(2 * n)
        self.xmat, self.xpos = d.xmat, d.xpos  # the link bodies' rows are written by run_period
        self.hc = np.zeros((MAX_CONTACTS, pk.HC_COLS))
        self.hout = np.zeros((MAX_CONTACTS, 6))
        self.ws = pk.Workspace(n)
        self._tables: list[AddressTable | None] = [None] * (MAX_CONTACTS + 1)  # run_period_at's, per contact count
        self._loaded: list = []  # the contacts whose rows ``hc`` holds (their point/force: views on ``hout``)
        self.reset()
        # load the compiled period now (numba's cache: 0.1-0.3 s on this machine kind), not in the first
        # period of a real-time run; with no ticks it only sets arm.tau_J from the current state
        pk.run_period_at(self._table_for(0), 0.0, 0, pk.LAW_JOINT, False, False, False)

    @staticmethod
    def _friction_constants(arm: ElasticArm) -> tuple[np.ndarray, float, np.ndarray]:
        """The rotors' friction-constraint regularisation R, reference coefficient β (a_ref = −β v)
        and inertia as MuJoCo computes them for this model (a scratch state with moving rotors)."""
        m, n = arm.model, arm.params.n
        d = mujoco.MjData(m)
        d.qpos[:] = arm.data.qpos
        d.qvel[n : 2 * n] = 1.0
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        m_rotor = np.diag(full)[n : 2 * n].copy()
        if np.any(full[n:, :n]) or np.any(full[n:, n:] - np.diag(np.diag(full[n:, n:]))):
            raise ValueError("CompiledIntegrator: the rotors must be decoupled bodies (hal/sim/mjcf.py)")
        r_fric = np.zeros(n)
        aref = 0.0
        for row in range(d.nefc):
            dof = int(d.efc_id[row])
            if d.efc_type[row] != mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF or not n <= dof < 2 * n:
                raise ValueError("CompiledIntegrator: only the rotors' frictionloss constraints are modelled")
            r_fric[dof - n] = d.efc_R[row]
            aref = -float(d.efc_aref[row] / d.efc_vel[row])
        if m.opt.integrator != mujoco.mjtIntegrator.mjINT_IMPLICITFAST:
            raise ValueError("CompiledIntegrator: the model must use the implicitfast integrator")
        return r_fric, aref, m_rotor

    def reset(self) -> None:
        self._release_contacts([])
        self._loaded = []
        # after ElasticArm.set_state the kinematics in mj_data are those of the current state
        self.qpos_prev[:] = self.qpos
        self.qvel_prev[:] = self.qvel

    def integrate(self, t0: float, n_ticks: int) -> None:
        arm = self.arm
        tab, contact = self.prepare()
        # the switches as plain scalars (the kernel stores them): no numpy item writes per period
        # run_period also writes the link bodies' xmat/xpos as after mj_step (those of the last step's start)
        pk.run_period_at(tab, t0, n_ticks, self.controller.law, arm.braked, arm.clamped, contact)

    def prepare(self) -> tuple[np.ndarray, bool]:
        """The human's active contacts loaded into the kernel's rows (when they changed): the address
        table of :func:`~anycontact.hal.sim.period_kernel.run_period_at` for them and whether there are
        any, for a caller that runs the period itself (:mod:`anycontact.hal.sim.command_period`)."""
        active = self.human.active
        nc = len(active)
        loaded = self._loaded  # _loaded_are, inline
        if nc and not (len(loaded) == nc and all(map(operator.is_, loaded, active))):
            if nc > MAX_CONTACTS:
                raise ValueError(f"more than {MAX_CONTACTS} simultaneous human contacts")
            # the active contacts' point_world / force_world become views on hout's rows: the
            # kernel's contact points and forces reach them without a copy
            self._load_contacts(active)
        tab = self._tables[nc]  # built once per contact count (_table_for), inline: one call less a period
        return (tab.table if tab is not None else self._table_for(nc)), nc > 0

    def _table_for(self, nc: int) -> np.ndarray:
        """run_period_at's address table for ``nc`` contacts (built on first use, then reused)."""
        tab = self._tables[nc]
        if tab is None:
            tab = self._tables[nc] = AddressTable(self._run_period_args(nc), pk.PERIOD_LAYOUT)
        return tab.table

    def _run_period_args(self, nc: int) -> tuple:
        """run_period's arrays (:data:`~anycontact.hal.sim.period_kernel.PERIOD_ARRAYS`) for ``nc`` contacts:
        every one lives as long as the arm (updated in place, never rebound), so their address table
        is built once per contact count."""
        arm, ctrl, ws = self.arm, self.controller, self.ws
        return (
            self.chain, self.chain_nom, self.rot, self.sc, self.flags, self.frictionloss, self.qpos, self.qvel,
            self.qpos_prev, self.qvel_prev, self.tau_m, ctrl.y, self.xfrc, ctrl.joint_targets, ctrl.cart_targets,
            ctrl.null_targets, self.hc[:nc], self.hout[:nc], arm.clamp_q, ws.buf, arm.tau_J, arm.sensor_bias,
            self.xmat, self.xpos,
        )  # fmt: skip

    def _release_contacts(self, keep: list) -> None:
        """Own arrays (copies of the views on ``hout``) for the loaded contacts not in ``keep``."""
        for a in self._loaded:
            if not any(a is b for b in keep):
                a.point_world, a.force_world = a.point_world.copy(), a.force_world.copy()

    def _loaded_are(self, active: list) -> bool:
        """Whether ``hc`` holds exactly these contacts (a contact's row never changes while it is
        active, so the rows are written only when the set changes)."""
        loaded = self._loaded
        return len(loaded) == len(active) and all(map(operator.is_, loaded, active))

    def _load_contacts(self, active: list) -> None:
        """Write the rows of ``hc`` for ``active`` and make each contact's ``point_world`` and
        ``force_world`` views on its row of ``hout`` (their values kept); a contact that is no longer
        loaded gets its own arrays back (copies), so a later contact's row never shows through it."""
        values = [(a.point_world.copy(), a.force_world.copy()) for a in active]
        self._release_contacts(active)
        self._loaded = list(active)  # references, so an identity cannot be reused by a new contact
        hc, hout = self.hc, self.hout
        for k, a in enumerate(active):
            hout[k, 0:3], hout[k, 3:6] = values[k]
            a.point_world, a.force_world = hout[k, 0:3], hout[k, 3:6]
            s = a.spec
            row = hc[k]
            row[pk.HC_LINK] = a.link
            row[pk.HC_PROFILE] = pk.PROFILE_FORCE if s.profile == "force" else pk.PROFILE_SPRING
            row[pk.HC_POINT : pk.HC_POINT + 3] = a.point_link
            row[pk.HC_DIR : pk.HC_DIR + 3] = s.direction
            row[pk.HC_FORCE] = s.force
            row[pk.HC_T0] = s.t_start
            row[pk.HC_RAMP] = s.ramp_s
            row[pk.HC_HOLD] = s.hold_s
            row[pk.HC_RELEASE] = s.release_s
            row[pk.HC_STIFF] = s.stiffness
            row[pk.HC_DAMP] = s.damping
            row[pk.HC_DEPTH] = s.depth
            row[pk.HC_ALONG] = a.touch_along_d
