"""Simulated recordings written as raw captures, and the demo of the whole chain."""
