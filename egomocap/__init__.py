"""Command-line tools of the egocentric motion-capture system (`egomocap ...`)."""
