"""The estimator service's configuration (``[services.estimator.config]``), typed.

The algorithm's keys (:class:`~anycontact.common.estimation.estimator.EstimatorConfig`:
``max_point_age_s``, ``force_only_when_detected``, ``compensate_bias``, ``fit_tolerance_abs`` /
``_rel`` and the sub-tables ``residual``, ``detection``, ``force``) plus the service's own:

- ``torque_source``: ``"measured"`` (default, τ_J as in the paper) or ``"commanded"``: the added
  torque of the command answering the previous cycle plus the KRC's gravity torque (motor friction
  and the torque loop's errors then enter r);
- ``producer``: whose commands to read for ``"commanded"`` (default ``"controller"``);
- ``wait``: how the service waits for its periodic input. ``"callback"`` (default): the step
  runs in the Zenoh callback that receives it. ``"hot"``: in a thread
  (:class:`anycontact.common.rt.HotWorker`) that sleeps until ``prewarm_us`` before the input is
  due, runs a dry step on shadow objects (if ``prewarm_us`` > 0), then spins up to ``spin_us``
  past the due time before it blocks; measured in the README's timing section (it costs CPU and
  did not beat the callback inside the full profile). ``prewarm_us`` + ``spin_us`` [µs] must stay
  below the period; both must be 0 with ``"callback"``.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from anycontact.common.estimation.estimator import EstimatorConfig
from anycontact.common.rt import check_wait


class EstimatorServiceConfig(EstimatorConfig, frozen=True):
    torque_source: Literal["measured", "commanded"] = "measured"
    producer: str = "controller"
    prewarm_us: Annotated[float, msgspec.Meta(ge=0.0, lt=1e5)] = 0.0
    wait: Literal["callback", "hot"] = "callback"
    spin_us: Annotated[float, msgspec.Meta(ge=0.0, lt=1e5)] = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_wait(self.wait, self.prewarm_us, self.spin_us)

    def algorithm(self) -> EstimatorConfig:
        """The algorithm's configuration (with ``commanded`` torque: the interval quadrature)."""
        fields = {f: getattr(self, f) for f in EstimatorConfig.__struct_fields__}
        if self.torque_source == "commanded":
            fields["residual"] = msgspec.structs.replace(self.residual, torque_quadrature="interval")
        return EstimatorConfig(**fields)
