"""Deploy tooling: the contract's message <-> vector conversions, bags and reports of recorded runs, ONNX export,
and the ament prefix the nodes are found by. The launcher that starts the nodes is `cogol_bringup.stack`, above them."""
