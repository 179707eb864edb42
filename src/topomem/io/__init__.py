"""Input and output: the map file (store, checks, signatures, folder locks), untrusted config files, data readers (COLD, CARMEN, ROS bags, simulator sources), features, exports.

May import the memory facade, model, slam, sim and params; never eval or the CLI.
"""
