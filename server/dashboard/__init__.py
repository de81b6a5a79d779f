"""The browser dashboard: static files served by the controller server (no build step)."""
