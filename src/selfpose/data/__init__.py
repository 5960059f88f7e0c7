"""Data: synthetic training scenes made with the system's renderer, and (later) BOP datasets."""
