"""Memory: keyframes, heading fusion under occlusion, feature-level re-identification (method §5-7)."""
