"""Device drivers (cameras, robots, grippers) behind typed Protocols, selected by URL."""
