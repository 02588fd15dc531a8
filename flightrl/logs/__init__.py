"""Logged flights: viewing them in Rerun, re-simulating them and reusing them for training
(`replay`)."""
