"""Energy-efficient rotary-wing UAV trajectories and user schedules under the generalised PECM.

Units everywhere: metres, seconds, watts, joules; rates in bit/s/Hz, energy efficiency in bit/J.
"""

__version__ = "0.1.0"
