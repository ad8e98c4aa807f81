"""Console scripts of afm_stage_sim (thin front ends over the core modules)."""
