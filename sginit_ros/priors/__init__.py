"""Self-supervised geometric priors: a ResNet-18 DepthNet (inverse depth) and
PoseNet (relative pose), their checkpoints, losses and trainer."""
