"""The controller service: one :class:`TorqueCommand` per cycle, from the pipeline's control stage.

Input stream (``input`` of :class:`~anycontact.services.controller.config.ControllerServiceConfig`):
``"estimate"`` (robot → estimator → controller: the :class:`ContactEstimate` carries the state it
answers) or ``"state"`` (the :class:`RobotState` directly, no contact). The message becomes one
:class:`~anycontact.common.control.law.ControlInput` through the pipeline's contact rule
(:mod:`anycontact.common.pipeline`), the :class:`~anycontact.common.control.stage.ControlStage`
(model → law → safety layer) computes τ_FRI in the Zenoh callback thread, and the command is
published at once with the ``seq`` it answers and the incoming stamps plus ``ctrl_recv``/``cmd_pub``.

Run-time changes: a Zenoh queryable on ``anycontact/<robot>/<controller>/config``. A query whose
payload is a JSON object (see :mod:`anycontact.common.control.gains`) is validated; a refused request
gets ``reply_err`` with ``{"ok": false, "error": "..."}`` and changes nothing; an accepted one is
applied at the start of the next cycle and answered ``{"ok": true, "applied": ..., "config": {...},
"mode": ..., ...}``. A query without payload returns the current configuration and status.

The controller never publishes a placeholder: if the law raises, the cycle gets no command (the
robot's fallback acts and counts it) and ``law_errors`` grows. What leaves is finite and within the
torque limits (the safety layer's saturation), and the robot's guard checks it again.
"""

from __future__ import annotations

import contextlib
import json
import time
from typing import Any

from anycontact.common import messages as m
from anycontact.common import topics
from anycontact.common.control.gains import GainError
from anycontact.common.control.law import ControlInput, Law, make_law
from anycontact.common.control.stage import ControlStage
from anycontact.common.pipeline import input_from_estimate_message, input_from_state_message, warm_up
from anycontact.services.controller.config import ControllerServiceConfig
from anycontact.services.runtime import Service, ServiceContext


class ControllerService(Service):
    def __init__(self, ctx: ServiceContext, law: Law | None = None) -> None:
        super().__init__(ctx)
        self.params = ctx.robot_params()
        cfg: ControllerServiceConfig = ctx.typed_config(self.params)
        self.cfg = cfg
        if law is None:
            where = ctx.profile.where(self.name, f"config.laws.{cfg.law}")
            law = make_law(cfg.law, cfg.law_table(), self.params, ctx.period_s, where)
        self.stage = ControlStage(self.params, law, ctx.period_s, cfg.safety,
                                  model_rotor_inertia=cfg.model_rotor_inertia)
        self.law = law
        warm_up(self.params, ctx.period_s)  # no cycle waits for a kernel compilation
        self.inp = ControlInput(n=self.params.n)
        self.counters.update({"commands": 0, "law_errors": 0, "config_queries": 0, "config_refused": 0})
        self._queryable: Any = None

    def setup(self) -> None:
        self.pub = self.publisher(self.topics.command(self.name))
        if self.cfg.input == "estimate":
            # the view decodes only what the controller reads of the estimate (same wire format)
            self.subscribe(self.topics.estimate, m.ContactEstimateView, self.on_estimate, span="controller",
                           control_from=topics.ESTIMATOR)
        else:
            self.subscribe(self.topics.state, m.RobotStateView, self.on_state, span="controller",
                           control_from=topics.ROBOT)
        assert self.zs is not None
        # size-checked, and a change request must carry the run key's tag (Service.queryable)
        self._queryable = self.queryable(self.topics.config(self.name), self.on_query)

    def teardown(self) -> None:
        if self._queryable is not None:
            with contextlib.suppress(Exception):
                self._queryable.undeclare()
            self._queryable = None

    def extra_counters(self) -> dict[str, int]:
        out = {f"safety_{k}": int(v) for k, v in self.stage.safety.counters.items()}
        out.update({f"ctrl_{k}": int(v) for k, v in getattr(self.law, "counters", {}).items()})
        return out

    def on_query(self, query: Any) -> None:
        """Run-time mode/gain change (JSON payload) or, without payload, the current configuration."""
        self.counters["config_queries"] += 1
        law: Any = self.law
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            if raw.strip():
                try:
                    req = json.loads(raw)
                except ValueError as exc:
                    raise GainError(f"payload is not JSON: {exc}") from None
                reply = self.stage.request(req)
            else:
                reply = {"ok": True, **self.stage.status()}
                if hasattr(law, "config_dict"):
                    reply["config"] = law.config_dict()
            if reply.get("ok"):
                query.reply(self.topics.config(self.name), json.dumps(reply).encode())  # who answers
            else:
                self.counters["config_refused"] += 1
                query.reply_err(json.dumps(reply).encode())
        except Exception as exc:  # GainError, bad JSON, anything: a clear error, nothing changed
            self.counters["config_refused"] += 1
            with contextlib.suppress(Exception):
                query.reply_err(json.dumps({"ok": False, "error": str(exc)}).encode())

    def on_state(self, st: m.RobotStateView) -> None:
        st.stamps.ctrl_recv = time.monotonic_ns()
        input_from_state_message(st, self.inp)
        self._answer(st.seq, st.epoch, st.stamps)

    def on_estimate(self, est: m.ContactEstimateView) -> None:
        est.stamps.ctrl_recv = time.monotonic_ns()
        input_from_estimate_message(est, self.inp)
        self._answer(est.state.seq, est.state.epoch, est.stamps)

    def _answer(self, seq: int, epoch: int, stamps: m.Stamps) -> None:
        try:
            tau = self.stage.step(self.inp)
        except Exception:
            self.counters["law_errors"] += 1
            return
        stamps.cmd_pub = time.monotonic_ns()
        cmd = m.TorqueCommand(seq=seq, epoch=epoch, stamps=stamps, tau=tau.tolist(), mode=m.MODE_TORQUE,
                              producer=self.name, law=self.law.name)
        self.pub.put(m.encode(cmd))
        self.counters["commands"] += 1


def run(ctx: ServiceContext) -> int:
    return ControllerService(ctx).run()
