"""The built-in sample city: SUMO traffic on generated and real networks, seen through a perception model."""
