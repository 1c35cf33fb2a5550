"""The ground-station side of the autopilot: an ArduSub vehicle on the wire (sans-IO core) and its
UDP endpoints."""
