"""The VO engine: dense bundle adjustment, update operators, keyframe frontend, facade."""
