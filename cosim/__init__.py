"""A generic FMI 2.0 co-simulation master on fmpy (see the master issue)."""
