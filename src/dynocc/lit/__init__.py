"""Lightning modules and data modules: losses, optimisers and metric logging live here
(networks are plain ``nn.Module`` s in ``dynocc.models``)."""
