# No live view (the default). `viewer=rerun` turns the rerun view on.
name: none
