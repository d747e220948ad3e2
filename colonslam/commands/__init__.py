"""The ``colonslam`` subcommands: each module parses its options, calls one library function and prints."""
