"""The `magman` command line. One module per topic registers its commands on the groups."""
