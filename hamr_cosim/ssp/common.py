"""What the SSP writer and reader share: namespaces, archive layout, our annotations."""

from __future__ import annotations

SSD_NAME = "SystemStructure.ssd"  # the archive's system structure (SSP 1.0, 5.1: the default entry)
SSV_NAME = "resources/parameters.ssv"
RESOURCES = "resources/"

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "hc": "https://github.com/hamr-cosim/ssp",  # our annotations' elements
}

# Reverse-domain annotation types (SSP 1.0 requires them unique to their owner).
SCENARIO_ANNOTATION = "org.hamr-cosim.scenario"  # the whole scenario document, TOML
MASTER_ANNOTATION = "org.hamr-cosim.master"  # on DefaultExperiment: the master's fixed step (SSP 1.0 has no field for it)

FMU_TYPE = "application/x-fmu-sharedlibrary"
IMPLEMENTATION = {"cs": "CoSimulation", "me": "ModelExchange"}  # [fmus.<role>] interface -> Component implementation


def q(prefix: str, tag: str) -> str:
    """An element name in Clark notation for lxml: q('ssd', 'System')."""
    return f"{{{NS[prefix]}}}{tag}"
