"""Many sequences (and the other heavy loops) through one executor: Ray when installed, else sequential."""
