# Online use (python pipelines/stream.py; not a DVC stage): one segment of data.source
# replayed through dynocc.runtime.StreamingForecaster, built from the pipeline's models.
models_dir: ${paths.models}       # where the segmenter and predictor checkpoints are
predictor: double_prong_predicted_ego   # a folder of <models_dir>/predictor; null: grids and masks only
segment: "0"                      # index into the source's segments, or a segment name
max_frames: null                  # null: the whole segment
realtime: false                   # true: paced at the sensor's 10 Hz; false: as fast as possible
precision: bf16                   # 32 | bf16 (where the CPU has native bf16; else 32, with a warning)
backend: openvino                 # torch | onnxruntime | openvino: the networks exported once, parity-checked (dynocc[onnx])
observed_frames: null             # the predictor's observed window, sweeps; null: as trained. 2 or more: fewer recurrent steps, other forecasts
summary_every: 10                 # sweeps between live latency lines (0: only the final one)
viewer: false                     # open the live rerun viewer (a display and dynocc[viewer])
viewer_address: 127.0.0.1         # the viewer listens here only (0.0.0.0: every interface, the whole network)
recording: null                   # write a rerun recording (.rrd) here (dynocc[viewer])
gif: null                         # write an animated GIF of the replay here
summary_path: null                # write the latency summary (JSON) here
