"""Verification studies behind ``pinflex verify ...``."""
