"""Sensor sources: the built-in orbit, datasets (TUM RGB-D, FunGraph3D, SceneFun3D), the synthetic world."""
