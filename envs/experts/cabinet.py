"""Scripted skills: in progress."""

SKILLS = {}
