"""Tracking and contour error evaluation of the X-Y circle test."""
