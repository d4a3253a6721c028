"""The estimator service's configuration (``[services.estimator.config]``), typed.

The algorithm's keys (:class:`~anycontact.common.estimation.estimator.EstimatorConfig`:
``max_point_age_s``, ``force_only_when_detected``, ``compensate_bias``, ``fit_tolerance_abs`` /
``_rel`` and the sub-tables ``residual``, ``detection``, ``force``) plus the service's own:

- ``torque_source``: ``"measured"`` (default, τ_J as in the paper) or ``"commanded"``: the added
  torque of the command answering the previous cycle plus the KRC's gravity torque (motor friction
  and the torque loop's errors then enter r);
- ``producer``: whose commands to read for ``"commanded"`` (default ``"controller"``).
"""

from __future__ import annotations

from typing import Literal

import msgspec

from anycontact.common.estimation.estimator import EstimatorConfig


class EstimatorServiceConfig(EstimatorConfig, frozen=True):
    torque_source: Literal["measured", "commanded"] = "measured"
    producer: str = "controller"

    def algorithm(self) -> EstimatorConfig:
        """The algorithm's configuration (with ``commanded`` torque: the interval quadrature)."""
        fields = {f: getattr(self, f) for f in EstimatorConfig.__struct_fields__}
        if self.torque_source == "commanded":
            fields["residual"] = msgspec.structs.replace(self.residual, torque_quadrature="interval")
        return EstimatorConfig(**fields)
