"""What crosses the network or lands in a log: messages, key expressions, MCAP files."""
