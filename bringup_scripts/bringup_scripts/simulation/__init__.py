"""The offline closed loop (runner), its metrics, shaped moves and their recordings."""
