"""Observers: state and disturbance estimators, pure blocks the controllers compose."""
