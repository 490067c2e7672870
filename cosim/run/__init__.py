"""One closed-loop run: scenarios, the scene, the plant wiring, the master, the closed loop,
ground-truth metrics, and the one-run entry point (``run_case``)."""
