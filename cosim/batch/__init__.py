"""Many cases of one scene: sweeps and studies, their executors."""
