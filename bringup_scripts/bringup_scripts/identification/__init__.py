"""Identification (regressor, estimate, decay modes, params file) and calibration."""
