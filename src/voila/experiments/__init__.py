"""Evaluation runs, tables and plots."""
