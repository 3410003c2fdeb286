"""Privileged scripted experts for CALVIN's 34 subtasks (``ScriptedExpert``), built from motion primitives."""

from envs.experts.policy import SKILLS, ScriptedExpert

__all__ = ["SKILLS", "ScriptedExpert"]
