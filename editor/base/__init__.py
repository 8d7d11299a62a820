"""What every room uses: where resources are, text safe for a terminal, Ctrl+C, the error tree (pure Python)."""
