"""AMOS Curator: the application (store, stage runners, CLI, web app)."""
