"""Rerun: the recording views and the screen layout."""
