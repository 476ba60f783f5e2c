"""Studies, reproduction, tuning, verification and the ``eabs`` command line."""
