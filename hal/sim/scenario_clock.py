"""The virtual human's scenario clock of an emulator (the sim bridge's, or the robot service's
in-process one): held until started on request.

With ``scenario_start = "on_request"`` the emulator runs (the arm at rest, the KRC answering, every
service able to come up) but the virtual human has no scenario until a query
``{"start": true}`` on ``anycontact/<robot>/sim/scenario`` arrives — the launcher sends it when
every service of the profile reports ready (its readiness barrier). The scenario is then installed
with its contact times shifted by the KRC time of that moment, t0: a contact at ``t_start`` in the
file touches at KRC time t0 + t_start. The shift is applied between two periods, in the link
thread (the emulator is not thread-safe), and the query's answer waits for it.

An empty query returns the status without changing anything. Both answers are one JSON object:
``{"ok", "scenario", "state": "waiting" | "running" | "none", "t0", "krc_time", "duration_s",
"contacts": [{"link", "t_start", "ramp_s", "hold_s", "release_s", "profile", "force", "direction"}]}``
with contact times relative to t0 [s] and ``duration_s`` the end of the last contact [s after t0].
A start that cannot be done (no scenario, the contact geometry fails at the arm's pose now, the
emulator not running periods) answers ``{"ok": false, "error": ...}`` and changes nothing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
from typing import Any

from anycontact.hal.sim.human import Scenario, load_scenario

#: [s] how long a start request waits for the link thread to install the scenario
START_WAIT_S = 3.0


def shifted(scenario: Scenario, t0: float) -> Scenario:
    """The same scenario with every contact ``t0`` [s] later."""
    contacts = tuple(dataclasses.replace(c, t_start=c.t_start + t0) for c in scenario.contacts)
    return dataclasses.replace(scenario, contacts=contacts)


def describe_contacts(scenario: Scenario | None) -> list[dict[str, Any]]:
    """The contacts as JSON-able dicts (times as in ``scenario``) [s, N]."""
    if scenario is None:
        return []
    return [{"link": c.link, "t_start": c.t_start, "ramp_s": c.ramp_s, "hold_s": c.hold_s,
             "release_s": c.release_s, "profile": c.profile, "force": c.force,
             "direction": [float(x) for x in c.direction]} for c in scenario.contacts]


class ScenarioClock:
    """Holds a scenario back until :meth:`on_query` is asked to start it (see the module docstring).

    ``held``: the scenario to run on request (None: the emulator's own scenario runs from KRC t = 0,
    ``immediate``; ``started_scenario`` is then that one). Call :meth:`on_period` once per emulator
    period from the thread that steps the emulator.
    """

    @classmethod
    def for_emulator(cls, emulator: Any, held_name: str | None) -> ScenarioClock:
        """The clock of ``emulator``: ``held_name`` (a scenario name or file, or None) is held back,
        its contact geometry checked at the emulator's start pose now (strict) and again at the pose
        when it starts; without one the emulator's own scenario runs from KRC t = 0."""
        held = None
        if held_name:
            q0 = emulator.params.home_q if emulator.config.q0 is None else emulator.config.q0
            held = load_scenario(held_name, emulator.params, q0)
        return cls(emulator, held, immediate=emulator.scenario)

    def __init__(self, emulator: Any, held: Scenario | None, immediate: Scenario | None = None) -> None:
        self.emulator = emulator
        self.held = held
        self.t0: float | None = None if held is not None else 0.0
        self.running = immediate if held is None else None  # the scenario (its own times) that runs
        self._requested = threading.Event()
        self._done = threading.Event()
        #: a start was requested and not installed yet: a plain attribute the link thread reads every
        #: period before it calls :meth:`on_period` (which decides; this is only a cheaper first test)
        self.pending = False
        self._error = ""
        self._lock = threading.Lock()

    # -- link thread -------------------------------------------------------------------------
    def on_period(self) -> None:
        """Install the held scenario if a start was requested (cheap when not)."""
        if not self._requested.is_set() or self._done.is_set():
            return
        emu = self.emulator
        t0 = float(emu.time)
        try:
            emu.set_scenario(shifted(self.held, t0))  # the geometry check runs at the arm's pose now
        except Exception as exc:  # ScenarioGeometryError, anything: no scenario, a clear answer
            emu.set_scenario(None)
            self._error = f"{type(exc).__name__}: {exc}"
            self._requested.clear()
        else:
            self.t0, self.running = t0, self.held
        self._done.set()
        self.pending = False

    # -- Zenoh thread ------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        sc = self.running or self.held
        if sc is None:
            state = "none"
        else:
            state = "running" if self.running is not None else "waiting"
        contacts = describe_contacts(sc)
        return {"ok": True, "scenario": sc.name if sc is not None else "", "state": state, "t0": self.t0,
                "krc_time": float(self.emulator.time), "contacts": contacts,
                "duration_s": max((c["t_start"] + c["ramp_s"] + c["hold_s"] + c["release_s"] for c in contacts),
                                  default=0.0)}

    def start(self, wait_s: float = START_WAIT_S) -> dict[str, Any]:
        """Start the held scenario (idempotent: a second start answers the first one's t0)."""
        with self._lock:
            if self.running is not None:
                return self.status()
            if self.held is None:
                return {"ok": False, "error": "this emulator has no scenario"}
            self._error = ""
            self._done.clear()
            self.pending = True  # before the event: on_period's clearing it then always comes after
            self._requested.set()
            if not self._done.wait(wait_s):
                self._requested.clear()
                self.pending = False
                return {"ok": False, "error": f"the emulator ran no period in {wait_s:g} s (is the robot connected?)"}
            if self._error:
                return {"ok": False, "error": self._error}
            return self.status()

    def on_query(self, query: Any) -> None:
        """The queryable's callback: empty payload = status, ``{"start": true}`` = start."""
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            req = json.loads(raw) if raw.strip() else {}
            if not isinstance(req, dict) or set(req) - {"start"}:
                reply = {"ok": False, "error": 'expected {} or {"start": true}'}
            else:
                reply = self.start() if req.get("start") else self.status()
            if reply.get("ok"):
                query.reply(query.key_expr, json.dumps(reply).encode())
            else:
                query.reply_err(json.dumps(reply).encode())
        except Exception as exc:  # bad JSON, anything: an error answer, nothing changed
            with contextlib.suppress(Exception):
                query.reply_err(json.dumps({"ok": False, "error": str(exc)}).encode())
