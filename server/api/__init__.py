"""The HTTP and WebSocket routes of the controller server (a thin shell)."""
