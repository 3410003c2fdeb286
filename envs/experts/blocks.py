"""Scripted skills: TODO family."""

SKILLS = {}
