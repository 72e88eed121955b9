"""What every stage shares and nothing else: errors, the shared vocabulary, config-schema
helpers, statistics, canonical JSON and atomic writes, code versions, learning-rate schedules and
the `--device` option.

Imports only the standard library, numpy and scipy at module level (torch only inside
`devices` when a device is resolved), so suite parsing and `--dry-run` stay light. Imports
nothing of `bench` outside `core` but the package version.
"""
