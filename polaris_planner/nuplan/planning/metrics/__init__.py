"""Scores read from the devkit's simulation reports."""
