"""Pivot and compliance sessions (placeholder)."""
