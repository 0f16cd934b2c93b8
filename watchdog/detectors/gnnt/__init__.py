"""GnnT (paper §3.2, B.2): ``model`` holds the torch modules, ``detector`` the fitted detector and
its ablations. Importing this package loads torch and torch-geometric."""
