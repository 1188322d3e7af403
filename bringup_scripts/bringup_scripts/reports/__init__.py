"""Reports of recordings: a recording's moves and metrics, rendering, comparison."""
