"""One router per resource: missions, steps, policies, the two websockets, health and metrics."""
