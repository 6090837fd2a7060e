# MLflow run tracking of every stage (dynocc.mlflow_runs).
enabled: true                     # false: no MLflow runs
experiment: dynocc                # MLflow experiment name
uri: null                         # tracking URI; null: sqlite:///<repo root>/mlflow.db
