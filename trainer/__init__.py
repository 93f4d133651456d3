"""The embedded descriptor trainer (HardNet family); reads exported patch files only."""
