"""Gymnasium + PyBullet replica of the CALVIN benchmark (scenes A-D), and the paper's real-robot task replicas."""
