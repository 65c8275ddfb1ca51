"""Property-based check (hypothesis): every selective-scan backend agrees with the recurrence on random shapes."""
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mvsmamba.ssm import selective_scan

def _recurrence(u, delta, A, B, C, D):
    """h_t = exp(delta_t A) h_{t-1} + delta_t B_t u_t, y_t = C_t h_t + D u_t, step by step in float64."""
    batch, dim, length = u.shape
    groups = B.shape[1]
    B = B.repeat_interleave(dim // groups, 1)
    C = C.repeat_interleave(dim // groups, 1)
    h = torch.zeros(batch, dim, A.shape[1], dtype=torch.float64)
    ys = []
    for t in range(length):
        h = torch.exp(delta[..., t, None] * A) * h + (delta[..., t] * u[..., t])[..., None] * B[..., t]
        ys.append((h * C[..., t]).sum(-1) + D * u[..., t])
    return torch.stack(ys, -1)


@settings(max_examples=25, deadline=None)
@given(batch=st.integers(1, 2), groups=st.sampled_from([1, 2]), per_group=st.integers(1, 3),
       length=st.integers(1, 70), state=st.integers(1, 5), seed=st.integers(0, 2**16))
def test_every_scan_backend_matches_the_recurrence_on_random_shapes(batch, groups, per_group, length, state, seed):
    g = torch.Generator().manual_seed(seed)
    dim = groups * per_group
    u = torch.randn(batch, dim, length, generator=g)
    delta = torch.rand(batch, dim, length, generator=g) * 0.5
    A = -torch.rand(dim, state, generator=g) - 0.1
    B, C = torch.randn(batch, groups, state, length, generator=g), torch.randn(batch, groups, state, length, generator=g)
    D = torch.randn(dim, generator=g)
    expected = _recurrence(*(t.double() for t in (u, delta, A, B, C, D)))
    for backend in ("reference", "chunked", "cpu"):
        y = selective_scan(u, delta, A, B, C, D, backend=backend)
        torch.testing.assert_close(y.double(), expected, rtol=1e-4, atol=1e-4, msg=backend)
