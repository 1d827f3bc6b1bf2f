"""The step is composed from exactly the effects a scene asks for (traced, not multiplied by 0)."""
import jax

import mpsjax
from mpsjax import neighbors


def _jaxpr(overrides):
    cfg = mpsjax.load_config(data={"scene": "swirl2d"},
                             overrides=["particles.spacing=0.1", *overrides])
    b = mpsjax.build(cfg)
    nb = neighbors.allocate(b.state.position, b.state.active, b.model.r_search, 0.05)
    step = b.step
    jx = jax.make_jaxpr(lambda p, s: step(p, s, nb.idx, 1e-3))(b.params, b.state)
    return str(jx), len(jx.jaxpr.eqns), b


def _count(jx_text):
    return jx_text.count(" = ")


def test_absent_effects_are_not_traced():
    base, n_base, b = _jaxpr(["scheme=MPS-HS-HL-ECS-GC-BK", "effects=[]"])
    assert b.model.effects == ()
    visc, _, bv = _jaxpr(["scheme=MPS-HS-HL-ECS-GC-BK", "effects=[viscosity]",
                          "fluid.viscosity=0.0"])
    grav, _, _ = _jaxpr(["scheme=MPS-HS-HL-ECS-GC-BK", "effects=[gravity]"])
    ac, _, ba = _jaxpr(["scheme=MPS-HS-HL-ECS-GC-BK-AC", "effects=[]"])
    assert ba.model.effects == ("anticlustering",)
    # the anti-clustering model's exact pair integrator uses expm1: present only with AC
    assert "expm1" in ac and "expm1" not in base
    # viscosity with nu = 0 is still traced when asked for (it is not multiplied away) ...
    assert _count(visc) > _count(base)
    # ... and absent when not asked for; gravity adds its own (small) term
    assert _count(grav) > _count(base)
    assert _count(ac) > _count(grav)
    # the collision correction (effects.collision) adds its own pair pass only when listed
    coll, _, bc = _jaxpr(["scheme=MPS-HS-HL-ECS-GC-BK", "effects=[collision]"])
    assert bc.model.effects == ("collision",) and _count(coll) > _count(base)


def test_cost_analysis_drops_with_fewer_effects():
    def flops(overrides):
        cfg = mpsjax.load_config(data={"scene": "swirl2d"},
                                 overrides=["particles.spacing=0.1", *overrides])
        b = mpsjax.build(cfg)
        nb = neighbors.allocate(b.state.position, b.state.active, b.model.r_search, 0.05)
        f = jax.jit(lambda p, s: b.step(p, s, nb.idx, 1e-3)[0].velocity)
        ca = f.lower(b.params, b.state).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        return ca["flops"]

    f0 = flops(["scheme=MPS-HS-HL-ECS-GC-BK", "effects=[]"])
    f1 = flops(["scheme=MPS-HS-HL-ECS-GC-BK", "effects=[viscosity]"])
    assert f1 > f0
