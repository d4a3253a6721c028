"""The robot service's outgoing messages built from the HAL's objects: the robot state of a cycle
and (simulation) the emulator's ground truth. Units and frames: :mod:`anycontact.common.messages`."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from anycontact.common import messages as m
from anycontact.hal.interface import Measurement


def fri_stats_message(meas: Measurement) -> m.FriStats:
    """The KRC's own link statistics of this measurement (answer rate, latency and jitter [s], miss
    rate, miss counter), as the state and the cycle timing carry them."""
    s = meas.stats
    return m.FriStats(answer_rate=float(s.answer_rate), latency=float(s.latency), jitter=float(s.jitter),
                      miss_rate=float(s.miss_rate), miss_counter=int(s.miss_counter))


def robot_state_message(meas: Measurement, robot: str, seq: int, qd: np.ndarray, qd_cutoff_hz: float,
                        period_s: float, commanding: bool, strategy: int, mirror: np.ndarray) -> m.RobotState:
    """The :class:`RobotState` of one cycle (``mirror``: scratch for the mirrored position)."""
    return m.RobotState(
        robot=robot,
        seq=seq,
        fri_seq=meas.send_seq,
        krc_time=float(meas.timestamp),
        period=float(meas.desired_msr_sample_time or period_s),
        q=meas.msr_jnt_pos.tolist(),
        qd=qd.tolist(),
        qd_cutoff_hz=qd_cutoff_hz,
        tau_J=meas.msr_jnt_trq.tolist(),
        tau_ext_krc=meas.est_ext_jnt_trq.tolist(),
        ft_ext_krc=meas.est_ext_tcp_ft.tolist(),
        gravity=meas.gravity.tolist(),
        mass_matrix=meas.mass_matrix.ravel().tolist(),
        q_cmd=meas.mirrored_jnt_pos(mirror).tolist(),
        cart_pos=meas.msr_cart_pos.tolist(),
        fri_state=int(meas.state),
        fri_quality=int(meas.quality),
        fri_stats=fri_stats_message(meas),
        control=int(meas.control),
        strategy=strategy,
        power=int(meas.power),
        error=int(meas.error),
        warning=int(meas.warning),
        in_torque_mode=commanding,
    )


def ground_truth_message(gt: Any, robot: str, seq: int = 0) -> m.GroundTruth:
    """Convert the emulator's ground-truth object (anycontact.hal.sim) into the wire message."""
    contacts = []
    for c in getattr(gt, "contacts", ()) or ():
        contacts.append(
            m.GroundTruthContact(
                link=int(c.link),
                point_link=np.asarray(c.point_link, float).tolist(),
                point_world=np.asarray(c.point_world, float).tolist(),
                force_world=np.asarray(c.force_world, float).tolist(),
            )
        )

    def vec(name: str, n: int = 7) -> list[float]:
        v = getattr(gt, name, None)
        return np.zeros(n).tolist() if v is None else np.asarray(v, float).ravel().tolist()

    msg = m.GroundTruth(
        robot=robot,
        seq=seq,
        time=float(getattr(gt, "time", 0.0)),
        stamp=time.monotonic_ns(),
        q=vec("q"),
        qd=vec("qd"),
        theta=vec("theta"),
        tau_J=vec("tau_J"),
        tau_ext=vec("tau_ext"),
        contacts=contacts,
    )
    for name in ("hand", "forearm"):
        pos, quat = getattr(gt, f"{name}_pos", None), getattr(gt, f"{name}_quat", None)
        if pos is not None and quat is not None:
            pose = np.concatenate([np.asarray(pos, float).ravel(), np.asarray(quat, float).ravel()])
            setattr(msg, f"{name}_pose", pose.tolist())
    return msg
