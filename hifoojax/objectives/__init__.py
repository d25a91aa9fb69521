"""Nonsmooth closed-loop objectives with exact derivative rules at the active pieces."""
