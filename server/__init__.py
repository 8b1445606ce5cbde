"""Operator console server: FastAPI REST API (server.app) and the viser 3D view."""
