"""MAVLink plumbing: the codec, transports, endpoints, the sim-link (HIL) mapping, signing, tlogs
and fuzzing."""
