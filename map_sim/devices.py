"""The torch device a training runs on (``--device`` of ``map-sim train``, ``chain`` and
``study``), checked before any episode is collected: a name torch does not know, a CUDA device
this machine does not have, or a kind the trainer does not support fails in one line."""

from __future__ import annotations

SUPPORTED = ("cpu", "cuda")


def torch_device(name: str):
    """``torch.device(name)``; ValueError naming --device where it is not one, not supported,
    or not here."""
    import torch  # here, not at module level: map_sim imports torch only where a command trains

    try:
        device = torch.device(name)
    except RuntimeError:
        raise ValueError(f"--device: {name!r} is not a torch device (cpu, cuda, cuda:N)") from None
    if device.type not in SUPPORTED:
        raise ValueError(f"--device: {name}: only {' and '.join(SUPPORTED)} are supported")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device: {name}: this torch ({torch.__version__}) sees no CUDA device here")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(f"--device: {name}: there are {torch.cuda.device_count()} CUDA device(s) here")
    return device
