"""hamr-cosim: co-simulation toolchain for planning and testing HAMR-VI locomotion."""

__version__ = "0.1.0"
