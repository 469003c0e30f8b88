"""Utilities below every layer: argument checks, thread limits, optional dependencies."""
