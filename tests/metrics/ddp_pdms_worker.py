"""Worker of the 2-process gloo test of PDMSMetrics (importable by spawned processes)."""

import torch

from feax.metrics import PDMSMetrics


def ddp_worker(rank, world, path, data):
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"file://{path}", rank=rank, world_size=world)
    m = PDMSMetrics()
    part = {k: torch.from_numpy(v[rank::world]) for k, v in data.items()}
    m.update(part)
    out = m.compute()
    torch.save({k: v.item() for k, v in out.items()}, f"{path}.{rank}")
    dist.destroy_process_group()
