"""Artefacts generated from a plan: the MCAP log, the figure, exports."""

from service.artefacts.mcap_writer import CHUNK_SIZE, COMPRESSION_LEVEL
from service.artefacts.plan_log import write_plan_log

__all__ = ["CHUNK_SIZE", "COMPRESSION_LEVEL", "write_plan_log"]
