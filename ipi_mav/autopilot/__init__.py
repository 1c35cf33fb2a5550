"""The autopilot program: its control core, intent (modes, arming, targets), failsafes,
parameters, missions, logs and process shell."""
