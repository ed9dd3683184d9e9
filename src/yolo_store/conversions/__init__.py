"""Converters between ROS messages, numpy and files: clouds, images, PCD, transforms, TUM sequences."""
