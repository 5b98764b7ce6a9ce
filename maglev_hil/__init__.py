"""maglev-hil: a hardware-in-the-loop controller service for magnetic-levitation rigs."""

__version__ = "0.1.0"
