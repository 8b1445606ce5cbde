"""Backends: implementations of controller.backend.Backend (simulator now, EtherCAT next)."""
