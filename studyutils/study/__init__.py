"""Paths, presets, seeding, figure helpers and off-screen rendering (serves every part)."""
