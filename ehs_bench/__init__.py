"""ehs-bench: hardware-in-the-loop bench for electro-hydraulic servo actuators."""

__version__ = "0.1.0"
