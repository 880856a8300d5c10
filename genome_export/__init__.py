"""From an evolved genome to a copter a person can build: ArduPilot parameter files, mounting sheets, bundles.

Command line: `spoc-export` (genome_export.cli). Contracts used by other parts of SPOC fleet:
`genome_export.params.genome_parameters` / `compare_parameters` (the sim vehicle and the fly coordinator).
"""

from .params import Param, compare_parameters, genome_parameters  # noqa: F401
