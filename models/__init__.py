"""Neural networks of the ARPS family. Knows no simulator and no results store."""
