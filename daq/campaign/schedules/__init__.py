"""Schedules shipped with daq; ``daq schedule --list`` names them."""
