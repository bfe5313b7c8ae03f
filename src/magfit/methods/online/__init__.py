"""Streaming estimators (EKF and RLS), each with its batch method."""
