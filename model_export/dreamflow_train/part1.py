"""Part 1 of the reference training pipeline, stage by stage, each cached
under `<out>/<stage>-<key>/` (the key hashes the settings the stage reads
and its upstream keys; a stage whose directory holds `done.json` is not
run again).

Stages: collect (train, id, ood) -> vae_local, vae_extended, context ->
latents -> predictors (mlp, fm, ddpm, cfm) -> evaluate (Table I) ->
export (.dfw f32/int8, runtime parity through `dreamflow stages`) ->
figures -> publish (weights/, model card, results table).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from dreamflow_export import config as model_config
from dreamflow_export.golden import from_inputs
from dreamflow_export.models import DreamFlowModel

from . import data, nets, trainer
from .settings import Settings

ROOT = Path(__file__).resolve().parents[2]  # the repository
EXPORT_DIR = ROOT / "model_export"
SPLITS = ("train", "id", "ood")
PREDICTOR_ORDER = ("mlp", "fm", "ddpm", "cfm")


def find_binary(explicit: Path | None = None) -> Path:
    """The `dreamflow` CLI: `explicit`, else `$DREAMFLOW_BIN`, else a release
    build of this checkout (built if needed)."""
    if explicit:
        return explicit
    env = os.environ.get("DREAMFLOW_BIN")
    if env:
        return Path(env)
    tqdm.write("building the runtime CLI (cargo build --release -p dreamflow-cli)")
    subprocess.run(["cargo", "build", "-q", "--release", "--locked", "-p", "dreamflow-cli"], cwd=ROOT, check=True)
    return ROOT / "target" / "release" / "dreamflow"


class Stage:
    """A cached stage: `run(dir)` fills `dir`, then `done.json` marks it."""

    def __init__(self, out: Path, name: str, key: str, timings: dict):
        self.dir = out / f"{name}-{key}"
        self.name, self.key, self.timings = name, key, timings

    def cached(self) -> bool:
        return (self.dir / "done.json").exists()

    def run(self, fn):
        if self.cached():
            info = json.loads((self.dir / "done.json").read_text())
            tqdm.write(f"[{self.name}] cached ({self.dir.name}, took {info['seconds']:.0f} s when run)")
            self.timings[self.name] = {"seconds": info["seconds"], "cached": True}
            return info.get("result")
        if self.dir.exists():
            shutil.rmtree(self.dir)
        self.dir.mkdir(parents=True)
        tqdm.write(f"[{self.name}] running -> {self.dir}")
        t0 = time.time()
        result = fn(self.dir)
        secs = time.time() - t0
        (self.dir / "done.json").write_text(json.dumps({"seconds": secs, "result": result}, indent=2))
        self.timings[self.name] = {"seconds": secs, "cached": False}
        tqdm.write(f"[{self.name}] done in {secs:.1f} s")
        return result


def _cos(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.cosine_similarity(a, b, dim=1)


def _r2(pred: torch.Tensor, true: torch.Tensor) -> float:
    sst = ((true - true.mean(0)) ** 2).sum()
    return float(1 - ((pred - true) ** 2).sum() / sst)


class Part1:
    def __init__(self, s: Settings, out: Path, weights_dir: Path | None, binary: Path | None):
        self.s, self.out, self.weights_dir = s, out, weights_dir
        self.binary = binary
        self.cfg = model_config.load(EXPORT_DIR / s.model_config)
        self.timings: dict = {}
        torch.set_num_threads(s.threads)
        k = s.key("collect", "seed")
        self.keys = {"collect": k}

    # ---------- stages ----------
    def collect(self) -> dict[str, Path]:
        c = self.s.collect
        st = Stage(self.out, "collect", self.keys["collect"], self.timings)

        def run(d: Path):
            metas = {}
            plan = [
                ("train", c.train_samples, c.seed_train, "training"),
                ("id", c.test_samples, c.seed_id, "training"),
                ("ood", c.test_samples, c.seed_ood, "pits"),
            ]
            for split, n, seed, source in plan:
                with tqdm(total=n, desc=f"collect {split}", unit="sample", mininterval=2) as bar:
                    metas[split] = data.collect(c, split, n, seed, source, d / split, progress=bar.update)
            return metas

        self.meta = st.run(run)
        return {sp: st.dir / sp for sp in SPLITS}

    def load_split(self, path: Path) -> dict:
        raw = data.load(path)
        cfg = self.cfg
        return {
            "local": trainer.cond_maps(cfg, raw["local"]),
            "extended": trainer.cond_maps(cfg, raw["extended"], torch.float16),
            "history": trainer.cond_history(cfg, raw["history"]),
            "next_obs": trainer.cond_obs(cfg, raw["next_obs"]),
            "velocity": torch.from_numpy(np.asarray(raw["velocity"], np.float32)),
            "raw": raw,
        }

    def train_vaes_and_context(self, sets: dict) -> dict:
        s, cfg = self.s, self.cfg
        enc_layers = cfg.networks["local_encoder"]
        models = {}
        for which, cells in (("local", cfg.map_cells), ("extended", 60 * 40)):
            key = s.key("vae", "seed", upstream=(self.keys["collect"], which))
            self.keys[f"vae_{which}"] = key
            st = Stage(self.out, f"vae_{which}", key, self.timings)
            model = nets.MapVae(cells, enc_layers, s.vae.decoder)

            def run(d: Path, model=model, which=which):
                info = trainer.train_vae(model, sets["train"][which], s.vae, s.seed + 11, f"vae {which}")
                torch.save(model.state_dict(), d / "model.pt")
                return info

            st.run(run)
            model.load_state_dict(torch.load(st.dir / "model.pt", weights_only=True))
            models[which] = model.eval()
        key = s.key("context", "seed", upstream=(self.keys["collect"],))
        self.keys["context"] = key
        st = Stage(self.out, "context", key, self.timings)
        ctx = nets.ContextNet(
            cfg.network_input("context_encoder"), cfg.networks["context_encoder"], cfg.obs_dim, s.context.decoder
        )

        def run_ctx(d: Path):
            t = sets["train"]
            info = trainer.train_context(ctx, t["history"], t["next_obs"], t["velocity"], s.context, s.seed + 12)
            torch.save(ctx.state_dict(), d / "model.pt")
            return info

        st.run(run_ctx)
        ctx.load_state_dict(torch.load(st.dir / "model.pt", weights_only=True))
        models["context"] = ctx.eval()
        return models

    def latents(self, sets: dict, models: dict) -> dict:
        out = {}
        with torch.no_grad():
            for sp, t in sets.items():
                out[sp] = {
                    "z_e": trainer.encode(models["local"].encode, t["local"]),
                    "z_big": trainer.encode(models["extended"].encode, t["extended"]),
                    "c": trainer.encode(models["context"].encode, t["history"]),
                }
        return out

    def train_predictors(self, lat: dict) -> dict:
        s, cfg = self.s, self.cfg
        up = (self.keys["vae_local"], self.keys["vae_extended"], self.keys["context"])
        models = {}
        t = lat["train"]
        for name in PREDICTOR_ORDER:
            key = s.key("predictor", "seed", upstream=up + (name,))
            self.keys[name] = key
            cls = nets.PREDICTORS[name]
            kw = {"steps": s.predictor.ddpm_steps} if name == "ddpm" else {}
            model = cls(cfg.latent_dim, cfg.context_dim, s.predictor.hidden, **kw)
            st = Stage(self.out, f"predictor_{name}", key, self.timings)

            def run(d: Path, model=model, name=name):
                info = trainer.train_predictor(model, t["z_e"], t["z_big"], t["c"], s.predictor, s.seed + 20)
                torch.save(model.state_dict(), d / "model.pt")
                return info

            st.run(run)
            model.load_state_dict(torch.load(st.dir / "model.pt", weights_only=True))
            models[name] = model.eval()
        return models

    @torch.no_grad()
    def evaluate(self, sets: dict, models: dict, lat: dict, preds: dict) -> dict:
        k = self.cfg.cfm_steps
        res: dict = {"recon_rmse_m": {}, "velocity": {}, "table1": {}, "floor": {}}
        for sp in ("train", "id", "ood"):
            t = sets[sp]
            n = min(t["local"].shape[0], 65_536)
            r = {}
            for which in ("local", "extended"):
                x = t[which][:n].float()
                rec = trainer.encode(lambda v, w=which: models[w].decoder(models[w].encode(v)), x)
                r[which] = float(((rec - x) ** 2).mean().sqrt())
            res["recon_rmse_m"][sp] = r
            if sp == "train":
                continue
            c = lat[sp]["c"]
            v = t["velocity"]
            est = c[:, :3]
            naive = torch.from_numpy(np.asarray(t["raw"]["history"][:, -1][:, [0, 1, 5]], np.float32))
            res["velocity"][sp] = {
                "rmse_cenet": ((est - v) ** 2).mean(0).sqrt().tolist(),
                "rmse_reported": ((naive - v) ** 2).mean(0).sqrt().tolist(),
            }
            z_e, z_big = lat[sp]["z_e"], lat[sp]["z_big"]
            cf = _cos(z_e, z_big)
            res["floor"][sp] = {"cos_mean": float(cf.mean()), "cos_std": float(cf.std()), "r2": _r2(z_e, z_big)}
            for name, m in preds.items():
                g = torch.Generator().manual_seed(99)
                p = torch.cat(
                    [m.predict(z_e[i : i + 8192], c[i : i + 8192], k, g) for i in range(0, z_e.shape[0], 8192)]
                )
                cs = _cos(p, z_big)
                res["table1"].setdefault(name, {})[sp] = {
                    "cos_mean": float(cs.mean()),
                    "cos_std": float(cs.std()),
                    "r2": _r2(p, z_big),
                    "mse": float(((p - z_big) ** 2).mean()),
                }
        # PyTorch inference time: batch 1 (median of 300 calls) and per sample at batch 4096
        zi, ci = lat["id"]["z_e"], lat["id"]["c"]
        for name, m in preds.items():
            g = torch.Generator().manual_seed(1)
            times = []
            for i in range(320):
                t0 = time.perf_counter()
                m.predict(zi[i : i + 1], ci[i : i + 1], k, g)
                times.append(time.perf_counter() - t0)
            b = min(4096, zi.shape[0])
            t0 = time.perf_counter()
            for _ in range(3):
                m.predict(zi[:b], ci[:b], k, g)
            per = (time.perf_counter() - t0) / 3 / b
            res["table1"][name]["time_ms_batch1"] = float(np.median(times[20:]) * 1e3)
            res["table1"][name]["time_ms_per_sample_batched"] = per * 1e3
        res["sizes"] = {sp: int(sets[sp]["local"].shape[0]) for sp in sets}
        return res

    # ---------- export ----------
    def deployment_model(self, models: dict, cfm: nets.Cfm) -> DreamFlowModel:
        """The runtime's model: trained local encoder (trunk + mean head),
        context encoder (trunk + mean head), CFM; the actor is all zeros
        (part 2 trains it), so the file commands zero."""
        m = DreamFlowModel(self.cfg)
        with torch.no_grad():
            m.local_encoder.load_state_dict(models["local"].encoder.state_dict())
            src = models["context"].encoder.linears()
            for dst, lin in zip(m.context_encoder.linears(), src, strict=True):
                dst.weight.copy_(lin.weight)
                dst.bias.copy_(lin.bias)
            for dst, lin in zip(m.cfm.linears(), cfm.net.linears(), strict=True):
                dst.weight.copy_(lin.weight)
                dst.bias.copy_(lin.bias)
            for lin in m.actor.linears():
                lin.weight.zero_()
                lin.bias.zero_()
        return m.eval()

    def find_binary(self) -> Path:
        return find_binary(self.binary)

    @torch.no_grad()
    def export(self, dm: DreamFlowModel, sets: dict, lat: dict) -> dict:
        from safetensors.numpy import load_file, save_file

        from dreamflow_export import cli as export_cli

        key = self.s.key("parity_samples", upstream=(self.keys["cfm"], self.keys["context"], self.keys["vae_local"]))
        st = Stage(self.out, "export", key, self.timings)
        self.export_dir = st.dir
        binary = self.find_binary()

        def run(d: Path):
            ckpt = d / "dreamflow-part1.pt"
            torch.save(dm.state_dict(), ckpt)
            result: dict = {"files": {}, "parity": {}}
            for dtype in ("f32", "int8"):
                dfw = d / f"dreamflow-go2-repr-{dtype}.dfw"
                rc = export_cli.main(
                    [
                        "convert",
                        str(ckpt),
                        "--config",
                        str(EXPORT_DIR / self.s.model_config),
                        "--out",
                        str(dfw),
                        "--dtype",
                        dtype,
                        "--report",
                        str(d / f"report-{dtype}.json"),
                    ]
                )
                if rc != 0:
                    raise RuntimeError(f"dreamflow-export convert ({dtype}) failed with {rc}")
                result["files"][dtype] = dfw.name
            for sp in ("id", "ood"):
                raw = sets[sp]["raw"]
                n = min(self.s.parity_samples, raw["local"].shape[0])
                map_raw = torch.from_numpy(np.asarray(raw["local"][:n], np.float32)).reshape(n, -1)
                obs_raw = torch.from_numpy(np.asarray(raw["history"][:n], np.float32))
                golden = from_inputs(dm, map_raw, obs_raw)
                z_e, c, z_hat = (torch.from_numpy(golden[k]) for k in ("z_e", "c", "z_hat"))
                gpath = d / f"golden-{sp}.safetensors"
                save_file(golden, str(gpath))
                z_big = lat[sp]["z_big"][:n]
                for dtype in ("f32", "int8"):
                    rpath = d / f"runtime-{sp}-{dtype}.safetensors"
                    p = subprocess.run(
                        [str(binary), "stages", str(d / result["files"][dtype]), str(gpath), "--out", str(rpath)],
                        capture_output=True,
                        text=True,
                    )
                    if p.returncode != 0:
                        raise RuntimeError(f"dreamflow stages failed: {p.stderr.strip()}")
                    tqdm.write(p.stdout.strip())
                    rt = load_file(str(rpath))
                    zh = torch.from_numpy(rt["z_hat_chained"])
                    cs_rt = _cos(zh, z_big)
                    timing = [ln for ln in p.stdout.splitlines() if "predict" in ln]
                    result["parity"][f"{sp}-{dtype}"] = {
                        "cases": n,
                        "z_e_max_abs_err": float((torch.from_numpy(rt["z_e"]) - z_e).abs().max()),
                        "c_max_abs_err": float((torch.from_numpy(rt["c"]) - c).abs().max()),
                        "z_hat_chained_max_abs_err": float((zh - z_hat).abs().max()),
                        "z_hat_chained_cos_to_pytorch_min": float(_cos(zh, z_hat).min()),
                        "runtime_cos_to_z_E_mean": float(cs_rt.mean()),
                        "runtime_cos_to_z_E_std": float(cs_rt.std()),
                        "pytorch_cos_to_z_E_mean": float(_cos(z_hat, z_big).mean()),
                        "runtime_predict_timing": timing[0] if timing else None,
                    }
                    rpath.unlink()
            return result

        return st.run(run)

    # ---------- figures ----------
    @torch.no_grad()
    def figures(self, sets: dict, models: dict, lat: dict, preds: dict, path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        dec = models["extended"].decoder
        rows = []
        for sp in ("id", "ood"):
            n = sets[sp]["local"].shape[0]
            for i in np.linspace(0, n - 1, 3, dtype=int).tolist():
                rows.append((sp, i))
        fig, axes = plt.subplots(len(rows), 5, figsize=(12, 2.6 * len(rows)))
        titles = ["extended (true)", "local (NaN grey)", "decode(z_E)", "decode(z_hat) CFM", "decode(MLP)"]
        cmap = matplotlib.colormaps["terrain"].copy()
        cmap.set_bad("0.6")
        for r, (sp, i) in enumerate(rows):
            ext = sets[sp]["extended"][i].float().reshape(60, 40).numpy()
            loc = np.asarray(sets[sp]["raw"]["local"][i], np.float32)
            pad = np.full((60, 40), np.nan, np.float32)
            pad[15:45, 10:30] = loc
            z_e, z_big, c = lat[sp]["z_e"][i : i + 1], lat[sp]["z_big"][i : i + 1], lat[sp]["c"][i : i + 1]
            zh = preds["cfm"].predict(z_e, c, self.cfg.cfm_steps)
            zm = preds["mlp"].predict(z_e, c, 1)
            imgs = [ext, pad, dec(z_big)[0].reshape(60, 40).numpy(), dec(zh)[0].reshape(60, 40).numpy()]
            imgs.append(dec(zm)[0].reshape(60, 40).numpy())
            cos = float(_cos(zh, z_big)[0])
            for j, im in enumerate(imgs):
                ax = axes[r, j]
                ax.imshow(im[:, ::-1], cmap=cmap, vmin=-0.8, vmax=1.0, origin="lower")  # +y (left) drawn left
                ax.set_xticks([])
                ax.set_yticks([])
                if r == 0:
                    ax.set_title(titles[j], fontsize=9)
            axes[r, 0].set_ylabel(f"{sp.upper()} #{i}\ncos(CFM)={cos:.3f}", fontsize=8)
        fig.suptitle(
            "Robot-centric, body x (forward) up, body y (left) left; heights in m, colours clipped to [-0.8, 1.0]",
            fontsize=9,
        )
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=80)
        plt.close(fig)


def run(s: Settings, out: Path, publish: Path | None, docs_img: Path | None, binary: Path | None = None) -> dict:
    t_all = time.time()
    p = Part1(s, out, publish, binary)
    paths = p.collect()
    tqdm.write("loading and conditioning the data")
    sets = {sp: p.load_split(paths[sp]) for sp in SPLITS}
    models = p.train_vaes_and_context(sets)
    t0 = time.time()
    lat = p.latents(sets, models)
    p.timings["latents"] = {"seconds": time.time() - t0, "cached": False}
    preds = p.train_predictors(lat)
    t0 = time.time()
    res = p.evaluate(sets, models, lat, preds)
    p.timings["evaluate"] = {"seconds": time.time() - t0, "cached": False}
    dm = p.deployment_model(models, preds["cfm"])
    res["export"] = p.export(dm, sets, lat)
    fig_dir = docs_img or (out / "img")
    t0 = time.time()
    p.figures(sets, models, lat, preds, fig_dir / "part1-latent-prediction.png")
    p.timings["figures"] = {"seconds": time.time() - t0, "cached": False}
    res["timings"] = p.timings
    res["total_seconds_this_run"] = time.time() - t_all
    res["keys"] = p.keys
    res["data_meta"] = p.meta
    res["smoke"] = s.smoke
    (out / "results-part1.json").write_text(json.dumps(res, indent=2))
    if publish is not None:
        from . import publish as pub

        pub.publish(p, models, preds, res, publish)
    return res
