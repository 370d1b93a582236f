"""The CUDA path end to end: train a small fedsac on the GPU, checkpoint it and evaluate it there.

Runs where torch sees a GPU; elsewhere it is skipped with the reason (the project builds and tests
without one). bench/paper_gpu.py times the paper's budget on the same path.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from client.evaluation import evaluate
from common.run_spec import RunSpec
from fedv2g.engine import LocalEngine, agent_from_checkpoint

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="torch sees no CUDA GPU on this machine")


def test_fedsac_trains_checkpoints_and_evaluates_on_cuda(tmp_path):
    cfg = RunSpec(algo="fedsac", num_server_rounds=2, episodes_per_round=2, device="cuda", eval_days=2, num_evs=4,
                  batch_size=16, learning_starts=24, gradient_steps=2)
    engine = LocalEngine(cfg, tmp_path, progress=False)
    history = engine.train()
    assert all(np.isfinite(m.sum) for m in history)
    assert next(engine.agent.nets.parameters()).is_cuda
    agent, _ = agent_from_checkpoint(tmp_path / "checkpoints" / "round-001.pt", device="cuda")
    report = evaluate(engine.env, agent, days=2)
    assert np.isfinite(report.sum)
    # the same run on the CPU starts from the same weights (random streams are drawn on the CPU)
    cpu = LocalEngine(cfg.model_copy(update={"device": "cpu"}), tmp_path / "cpu", progress=False)
    for (k, a), (_, b) in zip(LocalEngine(cfg, tmp_path / "again", progress=False).agent.nets.state_dict().items(),
                              cpu.agent.nets.state_dict().items(), strict=True):
        torch.testing.assert_close(a.cpu(), b, msg=k)
