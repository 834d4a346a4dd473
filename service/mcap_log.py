"""Temporary re-export during the restructuring (to be removed)."""

from service.artefacts.plan_log import write_plan_log as write_plan_log
