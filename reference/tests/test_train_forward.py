import torch

from ctadepth_ref.checkpoint import init_random
from ctadepth_ref.config import ModelConfig
from ctadepth_ref.synthetic import kitti_like_intrinsics, make_frames
from ctadepth_ref.train_forward import forward_train

torch.set_num_threads(2)
CFG = ModelConfig.tiny()


def _inputs(seed=0):
    fr = make_frames(CFG.height, CFG.width, CFG.all_offsets(), seed)
    frames = {o: torch.from_numpy(a)[None] for o, a in fr.items()}
    k = torch.tensor(kitti_like_intrinsics(CFG.height, CFG.width), dtype=torch.float32)
    return frames, k


def test_matches_inference_forward():
    """Eval mode: the training forward's stages and final output equal the inference trace."""
    model = init_random(CFG, 0)
    frames, k = _inputs()
    with torch.no_grad():
        trace = model(frames, k)
        out = forward_train(model, frames, k.view(1, 4))
    assert len(out["invd_full"]) == CFG.stages + 1
    tol = dict(atol=2e-5, rtol=1e-4)
    assert torch.allclose(out["invd"][0], trace["init/invdepth"], **tol)
    for o in CFG.all_offsets():
        assert torch.allclose(out["poses"][0][o], trace[f"init/pose{o}"], **tol)
    for s in range(1, CFG.stages + 1):
        assert torch.allclose(out["invd"][s], trace[f"stage{s}/invdepth"], **tol)
        assert sorted(out["poses"][s]) == sorted(CFG.refine_offsets)
        for o in CFG.refine_offsets:
            assert torch.allclose(out["poses"][s][o], trace[f"stage{s}/pose{o}"], **tol)
    assert torch.allclose(out["invd_full"][-1], trace["final/invdepth"], **tol)
    assert out["invd_full"][0].shape == (1, 1, CFG.height, CFG.width)


def test_per_sample_intrinsics_batch():
    """A batch with two calibrations equals the two single-sample runs."""
    model = init_random(CFG, 0)
    f0, k = _inputs(0)
    f1, _ = _inputs(1)
    k1 = k.clone()
    k1[2] = CFG.width - 1 - k1[2] + 3.0
    k1[0] *= 1.1
    frames = {o: torch.cat([f0[o], f1[o]]) for o in f0}
    with torch.no_grad():
        both = forward_train(model, frames, torch.stack([k, k1]))
        a = forward_train(model, f0, k.view(1, 4))
        b = forward_train(model, f1, k1.view(1, 4))
    for s in range(CFG.stages + 1):
        assert torch.allclose(both["invd_full"][s][0:1], a["invd_full"][s], atol=2e-5, rtol=1e-4)
        assert torch.allclose(both["invd_full"][s][1:2], b["invd_full"][s], atol=2e-5, rtol=1e-4)


def test_stage_start_detach():
    """In training mode invD and the poses are detached at each stage start: the stage-2 output
    does not depend (through invD) on the stage-1 output tensor."""
    model = init_random(CFG, 0)
    model.train()
    frames, k = _inputs()
    out = forward_train(model, frames, k.view(1, 4))
    g = torch.autograd.grad(out["invd"][2].sum(), out["invd"][1], allow_unused=True,
                            retain_graph=True)[0]
    assert g is None
    g = torch.autograd.grad(out["poses"][2][1].sum(), out["poses"][1][1], allow_unused=True,
                            retain_graph=True)[0]
    assert g is None
    # (invD0 and P0 still receive gradients from the stages through the LGE embedding, which
    # is computed from them once and feeds every CTA: that path is not a stage-start value.)
    # every parameter gets a gradient from the combined outputs
    loss = sum(x.mean() for x in out["invd_full"]) + sum(
        p.abs().mean() for d in out["poses"] for p in d.values())
    loss.backward()
    no_grad = [n for n, p in model.named_parameters() if p.grad is None]
    assert no_grad == []


def test_every_iteration_outputs():
    """every_iter=True adds one upsampled output per depth iteration (the sequence loss's inputs):
    the initial entry and every stage-end entry equal the per-stage outputs, the entries inside
    a stage differ from them, and nothing else changes."""
    model = init_random(CFG, 0)
    frames, k = _inputs()
    with torch.no_grad():
        stages = forward_train(model, frames, k.view(1, 4))
        iters = forward_train(model, frames, k.view(1, 4), every_iter=True)
    assert "invd_iter_full" not in stages
    seq = iters["invd_iter_full"]
    assert len(seq) == 1 + CFG.stages * CFG.iters
    for s in range(CFG.stages + 1):
        assert torch.equal(seq[s * CFG.iters], iters["invd_full"][s])
        assert torch.allclose(iters["invd_full"][s], stages["invd_full"][s], atol=1e-6)
    assert not torch.allclose(seq[1], seq[CFG.iters], atol=1e-6)
