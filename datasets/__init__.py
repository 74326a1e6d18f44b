"""mvframe's dataset plugin: adapters and exporters for capture formats, synthetic
ground-truth scenes and CPU reconstruction."""
