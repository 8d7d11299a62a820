"""The command line and the local web server of `unroll serve` (pure Python)."""
