"""A plain PyTorch eager twin of hnet's `backbone`, `se-sd` and `hnet` networks, timed like `hnet bench`.

This measures hnet's training step and inference against what a PyTorch user gets on the same
CPU: fp32, or bf16 autocast with channels-last memory. This twin builds the same networks from the
same equations (the ResNet18 encoder, per-scale fusion, OT-MEA blocks after encoder levels 2–4 and
decoder blocks 4–2, monodepth2's decoder, the view-synthesis loss of Eq. 7–9, Adam) the way a
PyTorch user would write them, and prints one JSON line per run with the fields of
`hnet bench --json` that compare: variant, precision, threads, train_step_s, infer_s, peak_rss_bytes.

Precision policy, as in hnet: under bf16, autocast runs the convolutions and matmuls in bf16 on
channels-last memory; Sinkhorn's iterations and the loss stay fp32.

Run through `scripts/twin-bench.sh`, which installs a full torch into its own venv and runs hnet
and the twin side by side. Timing is not a test: the numbers only compare within one run.
"""
import argparse
import json
import resource
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

ENCODER_CHANNELS = [64, 64, 128, 256, 512]
DECODER_CHANNELS = [16, 32, 64, 128, 256]
NUM_SCALES = 4


class BasicBlock(nn.Module):
    def __init__(self, c_in, c_out, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.downsample is None else self.downsample(x)))


class Encoder(nn.Module):
    """ResNet18 trunk with monodepth2's five feature levels."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        layers, c_in = [], 64
        for i, c_out in enumerate(ENCODER_CHANNELS[1:]):
            stride = 1 if i == 0 else 2
            layers.append(nn.Sequential(BasicBlock(c_in, c_out, stride), BasicBlock(c_out, c_out, 1)))
            c_in = c_out
        self.layers = nn.ModuleList(layers)

    def stem(self, image):
        return F.relu(self.bn1(self.conv1((image - 0.45) / 0.225)))

    def stage(self, level, x):
        if level == 1:
            x = F.max_pool2d(x, 3, 2, 1)
        return self.layers[level - 1](x)


class ReflectConv3x3(nn.Module):
    def __init__(self, c_in, c_out):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3)

    def forward(self, x):
        return self.conv(F.pad(x, (1, 1, 1, 1), mode="reflect"))


class Fusion(nn.Module):
    """§3.1's per-scale fusion: each branch convolves the concatenation of both, gated from zero."""

    def __init__(self, c):
        super().__init__()
        self.left, self.right = ReflectConv3x3(2 * c, c), ReflectConv3x3(2 * c, c)
        self.gate_left = nn.Parameter(torch.zeros(1, c, 1, 1))
        self.gate_right = nn.Parameter(torch.zeros(1, c, 1, 1))

    def forward(self, x):
        l, r = x.chunk(2)
        both = torch.cat([l, r], 1)
        return torch.cat([l + F.elu(self.left(both)) * self.gate_left, r + F.elu(self.right(both)) * self.gate_right])


def sinkhorn(cost, mu, nu, eps=0.1, iters=10):
    """Eq. 5 by Sinkhorn–Knopp scaling of K = exp(−C/ε), shifted so K's rows and columns peak at 1."""
    log_k = cost / -eps
    log_k = log_k - log_k.amax(2, keepdim=True)
    log_k = log_k - log_k.amax(1, keepdim=True)
    k = log_k.exp()
    v = torch.ones_like(nu)
    for _ in range(iters):
        u = mu / torch.bmm(k, v.unsqueeze(2)).squeeze(2)
        v = nu / torch.bmm(k.transpose(1, 2), u.unsqueeze(2)).squeeze(2)
    return u.unsqueeze(2) * k * v.unsqueeze(1)


class OtMea(nn.Module):
    """Mutual epipolar attention with an optimal-transport plan (Eq. 1, 4–5), both directions."""

    def __init__(self, c, reduction=2):
        super().__init__()
        inner = c // reduction
        self.query, self.key, self.value = nn.Conv2d(c, inner, 1), nn.Conv2d(c, inner, 1), nn.Conv2d(c, inner, 1)
        self.theta = nn.Conv2d(c, 1, 1)
        self.out = nn.Conv2d(inner, c, 1)
        with torch.no_grad():
            self.key.load_state_dict(self.query.state_dict())
            for p in (self.theta.weight, self.out.weight, self.out.bias):
                p.zero_()
            self.theta.bias.fill_(1.0)

    @staticmethod
    def rows(x):  # [N, C, H, W] → [N·H, W, C]
        n, c, h, w = x.shape
        return x.permute(0, 2, 3, 1).reshape(n * h, w, c)

    def forward(self, x):
        n, _, h, w = x.shape
        swap = lambda t: torch.cat(t.chunk(2)[::-1])
        q, k = F.normalize(self.query(x), dim=1), F.normalize(swap(self.key(x)), dim=1)
        value = self.value(x)
        masses = lambda t: (m := self.rows(F.relu(t)).squeeze(2) + 1e-6) / m.sum(1, keepdim=True)
        theta = self.theta(x)
        mu, nu = masses(theta).float(), masses(swap(theta)).float()
        cost = torch.exp(1.0 - torch.bmm(self.rows(q), self.rows(k).transpose(1, 2)))
        with torch.autocast("cpu", enabled=False):
            plan = sinkhorn(cost.float(), mu, nu)
        y = torch.bmm((plan * w).transpose(1, 2).to(value.dtype), self.rows(value))
        y = y.reshape(n, h, w, -1).permute(0, 3, 1, 2)
        return x + swap(self.out(y))


class Decoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.up = nn.ModuleList()
        for i in range(5):
            c_in = ENCODER_CHANNELS[4] if i == 4 else DECODER_CHANNELS[i + 1]
            c_skip = ENCODER_CHANNELS[i - 1] if i > 0 else 0
            c = DECODER_CHANNELS[i]
            self.up.append(nn.ModuleList([ReflectConv3x3(c_in, c), ReflectConv3x3(c + c_skip, c)]))
        self.heads = nn.ModuleList([ReflectConv3x3(DECODER_CHANNELS[s], 1) for s in range(NUM_SCALES)])
        with torch.no_grad():
            for h in self.heads:
                h.conv.bias.fill_(-4.0)
                h.conv.weight.mul_(0.01)


class Twin(nn.Module):
    def __init__(self, variant):
        super().__init__()
        self.siamese = variant != "backbone"
        attention = variant == "hnet"
        self.encoder = Encoder()
        self.fusion = nn.ModuleList([Fusion(c) for c in ENCODER_CHANNELS]) if self.siamese else None
        self.enc_att = nn.ModuleDict({str(l): OtMea(ENCODER_CHANNELS[l]) for l in (2, 3, 4)} if attention else {})
        self.decoder = Decoder()
        self.dec_att = nn.ModuleDict({str(i): OtMea(DECODER_CHANNELS[i]) for i in (4, 3, 2)} if attention else {})

    def forward(self, left, right):
        x = torch.cat([left, right])
        feats = [self.encoder.stem(x)]
        for level in range(1, 5):
            f = self.encoder.stage(level, feats[-1])
            if str(level) in self.enc_att:
                f = self.enc_att[str(level)](f)
            feats.append(f)
        if self.siamese:
            feats = [fuse(f) for f, fuse in zip(feats, self.fusion)]
        y, disps = feats[4], [None] * NUM_SCALES
        for i in range(4, -1, -1):
            c0, c1 = self.decoder.up[i]
            size = feats[i - 1].shape[2:] if i > 0 else x.shape[2:]
            parts = [F.interpolate(F.elu(c0(y)), size=size, mode="nearest")] + ([feats[i - 1]] if i > 0 else [])
            y = F.elu(c1(torch.cat(parts, 1)))
            if str(i) in self.dec_att:
                y = self.dec_att[str(i)](y)
            if i < NUM_SCALES:
                disps[i] = torch.sigmoid(self.decoder.heads[i](y)) * (10.0 - 0.01) + 0.01
        return disps


def resize(t, h, w):
    if t.shape[2:] == (h, w):
        return t
    shrink = h < t.shape[2] or w < t.shape[3]
    return F.interpolate(t, size=(h, w), mode="bilinear", align_corners=False, antialias=shrink)


def reconstruct(source, disp_px, sign):
    """View synthesis: sample `source` at x + sign·d (bilinear, border padding)."""
    b, _, h, w = source.shape
    xs = (torch.arange(w) + 0.5) * (2.0 / w) - 1.0
    ys = (torch.arange(h) + 0.5) * (2.0 / h) - 1.0
    gx = xs.view(1, 1, w).expand(b, h, w) + disp_px.squeeze(1) * (sign * 2.0 / w)
    grid = torch.stack([gx, ys.view(1, h, 1).expand(b, h, w)], 3)
    return F.grid_sample(source, grid, mode="bilinear", padding_mode="border", align_corners=False)


def pool3(x):
    return F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), 3, 1)


def photometric(x, y, alpha=0.85):
    """Eq. 7: α(1 − SSIM)/2 + (1 − α)|x − y|, with monodepth2's 3×3 SSIM."""
    c1, c2 = 0.01**2, 0.03**2
    mx, my = pool3(x), pool3(y)
    sx, sy, sxy = pool3(x * x) - mx * mx, pool3(y * y) - my * my, pool3(x * y) - mx * my
    ssim = (2 * mx * my + c1) * (2 * sxy + c2) / ((mx * mx + my * my + c1) * (sx + sy + c2))
    dssim = ((1 - ssim) / 2).clamp(0, 1).mean(1, keepdim=True)
    return alpha * dssim + (1 - alpha) * (x - y).abs().mean(1, keepdim=True)


def smoothness(disp, image):
    d = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
    dx, dy = (d[..., :-1] - d[..., 1:]).abs(), (d[..., :-1, :] - d[..., 1:, :]).abs()
    ix = (image[..., :-1] - image[..., 1:]).abs().mean(1, keepdim=True)
    iy = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def stereo_loss(disps, left, right):
    """Eq. 9 over 4 scales and both views (disparities in 0.1-baseline units, fx = 0.58 W)."""
    h, w = left.shape[2:]
    photo = smooth = 0.0
    for d in disps:
        d = d.float()
        dl, dr = d.chunk(2)
        for disp, target, source, sign in ((dl, left, right, -1.0), (dr, right, left, 1.0)):
            px = resize(disp, h, w) * (0.58 * 0.1 * w)
            photo = photo + photometric(target, reconstruct(source, px, sign)).mean()
            smooth = smooth + smoothness(disp, resize(target, *disp.shape[2:])) * (disp.shape[3] / w)
    n = 2 * len(disps)
    return photo / n + 1e-3 * smooth / n


def median_seconds(reps, warmup, f):
    for _ in range(warmup):
        f()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variant", choices=["backbone", "se-sd", "hnet"], default="hnet")
    p.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    bf16 = a.precision == "bf16"
    net = Twin(a.variant)
    left, right = torch.rand(a.batch, 3, a.height, a.width), torch.rand(a.batch, 3, a.height, a.width)
    if bf16:
        net = net.to(memory_format=torch.channels_last)
        left, right = left.contiguous(memory_format=torch.channels_last), right.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)

    def step():
        net.train()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            disps = net(left, right)
        loss = stereo_loss(disps, left, right)
        if not torch.isfinite(loss):
            raise SystemExit("twin: non-finite loss")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def infer():
        net.eval()
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            net(left, right)[0].float()

    train_s = median_seconds(a.reps, a.warmup, step)
    infer_s = median_seconds(a.reps, a.warmup, infer)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"impl": "pytorch", "torch": torch.__version__, "variant": a.variant, "precision": a.precision,
                      "height": a.height, "width": a.width, "batch": a.batch, "threads": torch.get_num_threads(),
                      "train_step_s": train_s, "infer_s": infer_s, "peak_rss_bytes": peak}))


if __name__ == "__main__":
    main()
