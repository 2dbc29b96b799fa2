"""The command-line tools beside the services (setup, calibrate, simulate, model, estimate, replay, ...)."""
