"""The C++ kernels as PyTorch operators: torch.library.opcheck passes on each (schema, fake implementation,
autograd), a wrong call is a ValueError naming the operator, and torch.compile runs the whole network through them
in one graph and matches eager."""
import functools

import pytest
import torch

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.aggregation import MambaAggregation
from mvsmamba.ssm import cpu_kernel
from mvsmamba.ssm.cpu_kernel import ops

pytestmark = pytest.mark.skipif(not cpu_kernel.available(), reason=f"no cpu kernel: {cpu_kernel.unavailable_reason()}")


def scan_args(dtype=torch.float32, optional=True, grad=True, dim=32, length=70, groups=2, d_state=16):
    gen = torch.Generator().manual_seed(0)

    def t(*shape, scale=1.0):
        return (scale * torch.randn(*shape, generator=gen, dtype=dtype)).requires_grad_(grad)

    u = t(2, dim, length)
    # positive step sizes (and bias), so that the scan stays finite also without softplus
    delta = (0.5 * torch.rand(2, dim, length, generator=gen, dtype=dtype)).requires_grad_(grad)
    A = (-torch.rand(dim, d_state, generator=gen, dtype=dtype) - 0.1).requires_grad_(grad)
    B, C = t(2, groups, d_state, length), t(2, groups, d_state, length)
    bias = (0.1 * torch.rand(dim, generator=gen, dtype=dtype)).requires_grad_(grad)
    D, z, bias = (t(dim), t(2, dim, length), bias) if optional else (None, None, None)
    return u, delta, A, B, C, D, z, bias


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("optional", [True, False], ids=["D-z-bias", "bare"])
def test_opcheck_the_scan(dtype, optional):
    torch.library.opcheck(ops.scan_forward, (*scan_args(dtype, optional), True, True))
    torch.library.opcheck(ops.scan_forward, (*scan_args(dtype, optional, grad=False), False, False))
    u, delta, A, B, C, D, z, bias = scan_args(dtype, optional, grad=False)
    _, last, checkpoints = ops.scan_forward(u, delta, A, B, C, D, z, bias, True, True)
    torch.library.opcheck(ops.scan_backward, (u, delta, A, B, C, D, z, bias, checkpoints, torch.randn_like(u),
                                              torch.randn_like(last), True))


@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("width", [4, 3])
def test_opcheck_the_convolution(bias, width):
    x = torch.randn(2, 8, 30, dtype=torch.float64, requires_grad=True)
    w = torch.randn(8, width, dtype=torch.float64, requires_grad=True)
    b = torch.randn(8, dtype=torch.float64, requires_grad=True) if bias else None
    for silu in (True, False):
        torch.library.opcheck(ops.conv_forward, (x, w, b, silu))
    torch.library.opcheck(ops.conv_backward, (x.detach(), w.detach(), None if b is None else b.detach(),
                                              torch.randn(2, 8, 30, dtype=torch.float64), True))


@pytest.mark.parametrize("change, message", [
    (lambda a: a.__setitem__(1, a[1].double()), "delta must be torch.float32 like the first argument"),
    (lambda a: a.__setitem__(0, a[0].transpose(1, 2).contiguous().transpose(1, 2)), "u must be contiguous"),
    (lambda a: a.__setitem__(3, a[3][:, :, :, :-1].contiguous()), r"B must be \(batch, G, N, L\)"),
    (lambda a: a.__setitem__(2, a[2][:-1].contiguous()), r"A must be \(dim=32, N\)"),
    (lambda a: a.__setitem__(2, torch.zeros(32, 300)), "N must be 1..256"),
    (lambda a: a.__setitem__(5, torch.ones(31)), r"D must be \(32,\)"),
    (lambda a: a.__setitem__(0, a[0].half()), "computes in float32 or float64"),
], ids=["dtype", "contiguity", "B", "A", "N", "D", "half"])
def test_a_wrong_call_is_an_error_naming_the_operator_never_a_kernel_run(change, message):
    args = list(scan_args(grad=False))
    change(args)
    with pytest.raises(ValueError, match=rf"mvsmamba::selective_scan_forward: {message}"):
        ops.scan_forward(*args, True, False)


def test_a_wrong_convolution_call_is_an_error():
    x, w = torch.randn(2, 8, 30), torch.randn(8, 17)
    with pytest.raises(ValueError, match=r"mvsmamba::causal_conv1d_forward: weight must be \(channels=8, K <= 16\)"):
        ops.conv_forward(x, w, None, True)
    with pytest.raises(ValueError, match="bias must be a CPU tensor|bias must be torch.float32"):
        ops.conv_forward(x, torch.randn(8, 4), torch.randn(8, dtype=torch.float64), True)


def small_network():
    """The full network (DM at 1/8, SDM at 1/4) in float64 on 3 views of 64x64: rounding cannot flip a winner."""

    torch.manual_seed(0)
    net = MVSMambaNet(aggregation=functools.partial(MambaAggregation, dm_scales=(0,), sdm_scales=(1,))).double()
    gen = torch.Generator().manual_seed(1)
    imgs = torch.rand(1, 3, 3, 64, 64, generator=gen, dtype=torch.float64)
    E = torch.eye(4, dtype=torch.float64).repeat(1, 3, 1, 1)
    E[0, 1:, 0, 3] = torch.tensor([20.0, -20.0], dtype=torch.float64)
    K = torch.tensor([[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]], dtype=torch.float64)
    proj = {}
    for stage, scale in zip(("stage1", "stage2", "stage3", "stage4"), (1 / 8, 1 / 4, 1 / 2, 1)):
        m = torch.zeros(1, 3, 2, 4, 4, dtype=torch.float64)
        m[:, :, 0] = E
        m[:, :, 1, :3, :3] = K
        m[:, :, 1, :2] *= scale
        m[:, :, 1, 3, 3] = 1
        proj[stage] = m
    return net, (imgs, proj, torch.tensor([[400.0, 900.0]], dtype=torch.float64))


def test_compile_traces_the_whole_network_in_one_graph_and_matches_eager():
    # fullgraph: any graph break (at the scan, the convolution or elsewhere) is an error
    net, inputs = small_network()
    compiled = torch.compile(net, backend="aot_eager", fullgraph=True)
    with torch.no_grad():
        expected = net.eval()(*inputs)["depth"]
        torch.testing.assert_close(compiled(*inputs)["depth"], expected, rtol=1e-10, atol=0)
    # training: the operators' registered autograd, through the traced graph
    net.train()
    torch.manual_seed(2)
    loss = net(*inputs)["stage4"]["attn_weight"].square().mean()
    grads = torch.autograd.grad(loss, list(net.parameters()), allow_unused=True)
    torch.manual_seed(2)
    compiled_loss = compiled(*inputs)["stage4"]["attn_weight"].square().mean()
    compiled_grads = torch.autograd.grad(compiled_loss, list(net.parameters()), allow_unused=True)
    torch.testing.assert_close(compiled_loss, loss, rtol=1e-10, atol=0)
    for (name, p), a, b in zip(net.named_parameters(), compiled_grads, grads):
        # a parameter the loss does not reach: None in eager, zeros from the traced graph
        a, b = (torch.zeros_like(p) if g is None else g for g in (a, b))
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-12, msg=name)


@pytest.mark.slow
def test_inductor_compiles_the_whole_network_and_matches_eager():
    # the default backend: minutes of C++ code generation on a 2-core machine, hence marked slow
    net, inputs = small_network()
    net.eval()
    with torch.no_grad():
        expected = net(*inputs)["depth"]
        actual = torch.compile(net, fullgraph=True)(*inputs)["depth"]
    assert ((actual - expected).abs().max() / expected.abs().max()).item() <= 1e-4
