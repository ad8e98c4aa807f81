"""Console scripts of afm_controllers: ``afm-sim`` and ``afm-fidelity``."""
