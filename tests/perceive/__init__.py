"""Tests of the perceive stage's LLM front end."""
