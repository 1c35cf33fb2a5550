"""The link emulator: its sans-IO impairment cores and its process shell."""
