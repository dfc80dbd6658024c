"""What the edge and the companion must agree on: wire records, keys, site config."""
