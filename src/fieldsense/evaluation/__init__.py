"""Scoring estimates against a truth: metrics and a real flight's score over time, with figures."""
