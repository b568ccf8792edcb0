"""The frontend: motion filter, keyframe decisions and graph, initializers, two-view poses and
the VisualOdometry facade."""
