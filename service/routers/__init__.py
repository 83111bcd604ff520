"""One router per resource: missions, steps, the two websockets, health and metrics."""
