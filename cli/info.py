"""`tinode info`: what a model file holds."""

from __future__ import annotations

import click

from ..evaluate import normalized
from ..integration import name as integrator_name
from ..modelfile import load_model, measured_start_rate
from ..progress import format_duration
from ..solver import DISTILLED_FIRST_ROUND, START_INTEGRATOR
from ..validation import format_raw


def _settings_line(settings: dict) -> str:
    keys = ["objective", "width", "depth", "activation", "batch", "lr", "lr_floor", "warmup", "ema", "clip",
            "seed", "steps", "time_s", "wrist", "arms", "reach", "fold", "wrist_condition", "wrist_shift",
            "frame_noise", "wrist_point"]
    if settings.get("objective") == "ml":
        keys += ["ml_steps", "ml_method", "trace", "probe"]
    else:
        keys += ["time_sampling"]
    return ", ".join(f"{k}={settings[k]}" for k in keys if k in settings)


def _reused_text(reused: dict | None, template: str) -> str:
    """``template`` filled with the factors a run copied (1-based) and where from; '' for a run that copied none."""
    if not reused or not reused.get("factors"):
        return ""
    return template.format(", ".join(str(k + 1) for k in reused["factors"]), reused["from"])


@click.command("info")
@click.argument("model")
@click.option("--history", "show_all", is_flag=True, help="Print every validation, not only the last few.")
def command(model, show_all):
    """Describe MODEL (a .tinode file or a built-in robot's model): robot, joints,
    training settings, parameter count, training history and metrics.
    """
    m = load_model(model)
    r, t = m.robot, m.training
    click.echo(f"model     {m.path}")
    made_from = ""
    if r.source.get("format") == "mjcf":
        made_from = f" (from the MJCF file {r.source.get('file')})"
    elif r.source.get("format") == "xacro":
        args = " ".join(f"{k}:={v}" for k, v in (r.source.get("args") or {}).items())
        made_from = f" (expanded from {r.source.get('file')}{' ' + args if args else ''})"
    click.echo(f"robot     {r.name}{made_from}: {r.dof} joints, base {r.base}, end effector(s) {', '.join(r.ee_links)}")
    for name, lo, hi in zip(r.joint_names, r.lower, r.upper):
        click.echo(f"  {name:24s} [{lo:+.4f}, {hi:+.4f}]")
    click.echo(f"flow      {len(m.factors)} factor(s), {m.n_parameters:,} parameters"
               f"{' (format 1: one network, no folding)' if m.version == 1 else ''}")
    for f, c in zip(m.factors, m.flow.configs):
        if f.ee is None:
            seen = "every target pose" + (" and wrist point" if f.wrist_point else "")
        else:
            what = {"rotation": "rotation", "pose": "pose", "pose+wrist": "pose and wrist point"}[f.condition]
            seen = (f"the target {what} of {r.ee_links[f.ee]} seen from the link above "
                    f"{r.joint_names[f.joints[0]]}")
        click.echo(f"  {len(f.joints):2d} joints {', '.join(r.joint_names[j] for j in f.joints)}")
        click.echo(f"           given {seen}; width {c.width} x depth {c.depth}, {c.activation}")
    if m.start_flow is not None:
        st = m.start_training or {}
        c = m.start_flow.configs[0]
        click.echo(f"starts    a start flow draws refinement starts: width {c.width} x depth {c.depth}, "
                   f"{m.start_flow.n_parameters():,} parameters, {st.get('step') or 0:,} steps in "
                   f"{format_duration(st.get('elapsed_s') or 0.0)}"
                   + _reused_text(st.get("reused"), " (factor(s) {} copied from {}, held fixed)"))
        taught = (st.get("settings") or {}).get("distill")
        if st.get("teacher_step") is not None:
            # Made by `tinode train` at its end (tinode.distill), from the flow above.
            taught = f"this model's own flow at the end of its training (step {st['teacher_step']:,})"
        if taught is not None:
            click.echo(f"          distilled from {taught}: trained on "
                       f"{st['settings'].get('distill_pairs') or 0:,} of its latents and the joints its flow "
                       f"carries them to; a solve's first round draws from it with "
                       f"{integrator_name(DISTILLED_FIRST_ROUND)}, later rounds with {integrator_name(START_INTEGRATOR)}")
        if m.start_flow.factors != m.flow.factors:
            click.echo(f"          its own split: factors "
                       f"{' + '.join(str(len(f.joints)) for f in m.start_flow.factors)}")
        rate, measured = measured_start_rate(m.start_metrics), m.start_metrics.get("eval")
        if rate is not None:
            how = (f"`tinode eval --save`: {measured['samples']} per target, {measured['integrator']}, latent std "
                   f"{measured['latent_std']:g}" if measured else "stored in the file")
            click.echo(f"          its starts refine exactly {100 * rate:.1f} % of the time ({how}); a solve's "
                       f"first round is sized by it")
        else:
            click.echo("          its per-start exact rate is not measured (`tinode eval --save`): a solve's "
                       "first round assumes two thirds")
    else:
        click.echo("starts    from the flow above (no start flow)")
    if m.collision is not None:
        click.echo(f"collision {m.collision.summary()} (`tinode collisions` shows the pairs)")
    elif m.collision_stored:
        click.echo("collision none: the URDF has no <collision> elements (solves check nothing; see --geometry)")
    else:
        click.echo("collision not stored: built from the stored URDF when a solve checks it")
    folded = [r.joint_names[j] for j in range(r.dof) if m.space.folded[j]]
    if folded:
        click.echo(f"folded    {', '.join(folded)} (to one turn for the flow)")
    settings = t.get("settings", {})
    click.echo(f"training  {_settings_line(settings)}")
    click.echo(f"          {t.get('step', 0):,} steps, {t.get('samples', 0):,} samples, "
               f"{format_duration(t.get('elapsed_s', 0.0))}, {t.get('world_size', 1)} rank(s) on "
               f"{t.get('device', '?')}, {'finished' if t.get('finished') else 'unfinished (checkpoint)'}")
    reused = _reused_text(t.get("reused"), "          factor(s) {} copied from {} and held fixed; the steps "
                                           "above trained the others")
    if reused:
        click.echo(reused)
    history = t.get("history", [])
    if history:
        shown = history if show_all else history[-5:]
        click.echo(f"history   {len(history)} validation(s)" + ("" if show_all else ", last ones:"))
        for h in shown:
            loss = "" if h.get("loss") is None else f" loss {h['loss']:.4f}"
            click.echo(f"  step {h['step']:>8,} {format_duration(h['elapsed_s']):>7s}{loss} | "
                       f"{format_raw(h['raw'])}")
    metrics = m.metrics
    if metrics.get("raw"):
        click.echo(f"metrics   raw IK error at step {metrics.get('step')}, {metrics.get('targets')} targets, "
                   f"{metrics.get('integrator')}{', EMA weights' if metrics.get('ema') else ''}:")
        for raw in metrics["raw"]:
            for key, unit in (("pos_mm", "mm"), ("rot_deg", "deg")):
                s = raw[key]
                click.echo(f"  std {raw['std']:<4g} {unit:3s} median {s['median']:9.3f}  mean {s['mean']:9.3f}  "
                           f"p90 {s['p90']:9.3f}  p98 {s['p98']:9.3f}")
    else:
        click.echo("metrics   none")
    tuned = metrics.get("raw_integrator")
    if tuned:
        c, s0 = tuned["chosen"], tuned["untuned"]
        click.echo(f"raw       integrator {c['integrator']} per factor (`tinode tune`, {tuned['targets']} targets, "
                   f"latent std {tuned['latent_std']:g}): median {c['position_mm']:.2f} mm {c['rotation_deg']:.2f} deg "
                   f"(with {s0['integrator']}: {s0['position_mm']:.2f} mm {s0['rotation_deg']:.2f} deg)")
    else:
        click.echo("raw       integrator rk4-8 (not measured for this model: `tinode tune`)")
    if metrics.get("eval"):
        e = normalized(metrics["eval"])
        p, cnf, uni = e["protocol"], e["refined"]["flow_starts"], e["refined"]["uniform_starts"]
        click.echo(f"eval      {p['targets']} x {p['samples']}, {integrator_name((p['method'], p['steps']))}, latent std "
                   f"{p['latent_std']:g} ({e['machine']['date']}): raw median {e['raw']['position_mm']['median']:.1f} "
                   f"mm / {e['raw']['rotation_deg']['median']:.2f} deg; refined starts exact {100 * cnf['exact_rate']:.1f} %"
                   f" (uniform starts {100 * uni['exact_rate']:.1f} %)")
    click.echo(f"resumable {'yes' if m.resumable else 'no (inference-only export)'}")
