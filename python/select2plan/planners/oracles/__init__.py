"""The oracles: privileged, non-VLM references that know the environment's truth.

- :class:`OracleTPVPlanner` (:mod:`.tpv`): the synthetic TPV world's ground truth, a
  :class:`~select2plan.planners.base.TPVPlannerProtocol`;
- :class:`OracleFPVPlanner` (:mod:`.fpv`): follows the FPV environment's shortest path, an
  :class:`~select2plan.planners.base.FPVPolicy`.
"""

from select2plan.planners.oracles.fpv import OracleFPVPlanner, bearing_of
from select2plan.planners.oracles.tpv import OracleTPVPlanner

__all__ = ["OracleFPVPlanner", "OracleTPVPlanner", "bearing_of"]
