"""Sweep plans shipped with daq (``daq sweep --list``)."""
