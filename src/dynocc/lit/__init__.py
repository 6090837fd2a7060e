"""Lightning modules and data modules: losses, optimisers and metric logging live here
(networks are plain ``nn.Module`` s in ``dynocc.models``).

    segmenter.py        the static/dynamic segmenter module (SalsaNext, LiDAR-MOS losses)
    segmenter_data.py   its data: store frames as inputs, labels and scored cells
    predictor.py        the occupancy predictor module, delegating to a family
    families/           the predictor families, one file each (plug-ins)
    evaluation.py       evaluation shared by the predictors and the baselines (ForecastModule),
                        and the trivial baselines as modules (BaselineModule)
    predictor_data.py   the predictor data: windows of eOGM frames
    data.py             train / val / test loader plumbing shared by both data modules
    losses.py           Lovasz-softmax and weighted cross-entropy
    artifacts.py        checkpoints, figures and the stage MLflow logger
"""
