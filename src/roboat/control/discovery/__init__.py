"""Configuration discovery: know the platform's shape without being told (Remark 1).

* :mod:`.reports` -- the platform from latch reports (what each hull's latches sense);
* :mod:`.layout` -- comparing layouts (correct, equivalent), the changes a platform can
  undergo, random platforms;
* :mod:`.yaw`, :mod:`.bank`, :mod:`.offsets`, :mod:`.identify` -- discovery from motion:
  the yaw response to each thruster reveals every hull's moment arms;
* :mod:`.supervisor` -- :class:`LayoutSupervisor`, which sits between the loop and a
  controller, converts the antenna's fix to the centre of mass, excites only while the
  layout is uncertain (in the allocation's null space), and tells the controller every
  layout it finds.
"""

from __future__ import annotations

from .identify import DiscoveryOptions, Finding
from .layout import (canonical_cells, classify, equivalent, latch_candidates, random_platform,
                     same_layout, unlatch_candidates)
from .reports import LatchReportError, LatchReports, latch_reports, platform_from_reports
from .supervisor import LayoutSupervisor, guess_platform

__all__ = ["DiscoveryOptions", "Finding", "LayoutSupervisor", "LatchReports", "LatchReportError",
           "canonical_cells", "classify", "equivalent", "guess_platform", "latch_candidates",
           "latch_reports", "platform_from_reports", "random_platform", "same_layout",
           "unlatch_candidates"]
