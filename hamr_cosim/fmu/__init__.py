"""FMU export: FMI 2.0 and 3.0 Co-Simulation FMUs (and Model Exchange for the circuits that are
ODEs) from hamr-cosim's model definitions.

A model definition (electrical/*.py, mechanical/*.py, fmus/models/*.py) returns an `FmuSpec`:
its variables (names, causality, units, start values from the parameter file), its C hooks and
any CasADi functions to generate.  `build_fmus()` turns specs into .fmu archives with the one
shared C core and its FMI 2 / FMI 3 API layers in fmus/wrapper/.
"""

from hamr_cosim.fmu.spec import FmuSpec, Variable, vector

__all__ = ["FmuSpec", "Variable", "vector"]
