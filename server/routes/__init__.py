"""One router per resource, all mounted under /api/v1 by server.app.create_app."""
