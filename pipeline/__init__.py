"""Pure image processing for AMOS Curator: no store, no UI."""
