"""Self-supervised geometric priors at inference: a ResNet-18 DepthNet (inverse depth) and
PoseNet (relative pose), their checkpoint files and the Priors facade the engine uses."""
