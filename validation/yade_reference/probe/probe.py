# Probe of the installed YADE 2023.02a: defaults + step-by-step verification via O.subStepping.
import sys, math, json
print("VERSION", version)
R = 1e-2; Y = 1e9; nu = 0.3; rho = 2600.0; sigma0 = 1e-3 * Y
N = 2; a = 4 * R / math.sqrt(3)
O.periodic = True
L = N * a
O.cell.hSize = Matrix3(L, 0, 0, 0, L, 0, 0, 0, L)
mat = O.materials.append(FrictMat(young=Y, poisson=nu, frictionAngle=0.0, density=rho))
for i in range(N):
    for j in range(N):
        for k in range(N):
            for b in [(0, 0, 0), (0.5, 0.5, 0.5)]:
                O.bodies.append(sphere(((i + b[0]) * a, (j + b[1]) * a, (k + b[2]) * a), R, material=mat))
K = len(O.bodies)
doneIter = []
def done():
    doneIter.append(O.iter); O.pause()
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb()], verletDist=0.05 * R),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom()], [Ip2_FrictMat_FrictMat_MindlinPhys()],
                    [Law2_ScGeom_MindlinPhys_Mindlin(label='hertz')]),
    PeriTriaxController(goal=(-sigma0, -sigma0, -sigma0), stressMask=7, maxStrainRate=(0.1, 0.1, 0.1),
                        maxUnbalanced=1e-3, relStressTol=1e-3, doneHook='done()', label='triax'),
    NewtonIntegrator(damping=0.9, label='newton'),
]
O.dt = 0.5 * PWaveTimeStep()
print("DT", O.dt, "expected 0.5*R/sqrt(Y/rho)=", 0.5 * R / math.sqrt(Y / rho))
t = triax
print("TRIAX_DEFAULTS growDamping=%g globUpdate=%d absStressTol=%g relStressTol=%g maxUnbalanced=%g dynCell=%s currUnbalanced=%s" % (
    t.growDamping, t.globUpdate, t.absStressTol, t.relStressTol, t.maxUnbalanced, t.dynCell, t.currUnbalanced))
print("CELL homoDeform=", O.cell.homoDeform)
nw = newton
print("NEWTON damping=%g gravity=%s dampGravity=%s exactAsphericalRot=%s kinSplit=%s" % (nw.damping, nw.gravity, nw.dampGravity, nw.exactAsphericalRot, nw.kinSplit))
print("NEWTON has rotAlgorithm:", hasattr(nw, 'rotAlgorithm'))
ig = O.engines[2].geomDispatcher.functors[0]
print("IG2 interactionDetectionFactor=", ig.interactionDetectionFactor)
print("MindlinPhys attrs alpha?", hasattr(MindlinPhys(), 'alpha'))
print("LAW2 neverErase=%s calcEnergy=%s includeAdhesion=%s" % (hertz.neverErase, hertz.calcEnergy, hertz.includeAdhesion))

O.subStepping = True
names = ['prologue', 'ForceResetter', 'Collider', 'InteractionLoop', 'PeriTriax', 'Newton', 'epilogue']
def stepSub():
    # run one full iteration sub-step by sub-step; return snapshots
    snaps = {}
    for s in range(len(O.engines) + 2):
        sub = O.subStep
        # snapshot BEFORE running sub-step 'sub'
        snaps[sub] = dict(hSize=Matrix3(O.cell.hSize), velGrad=Matrix3(O.cell.velGrad), prevVelGrad=Matrix3(O.cell.prevVelGrad),
                          trsf=Matrix3(O.cell.trsf),
                          pos=[Vector3(b.state.pos) for b in O.bodies], vel=[Vector3(b.state.vel) for b in O.bodies],
                          stress=Vector3(t.stress), stiff=Vector3(t.stiff), prevGrow=Vector3(t.prevGrow), strain=Vector3(t.strain),
                          iter=O.iter, cu=t.currUnbalanced)
        if sub == 4:
            sumS = [0, 0, 0]; n = 0
            for I in O.interactions:
                if not I.isReal: continue
                nn = I.geom.normal
                for i in range(3): sumS[i] += abs(nn[i]) * I.phys.kn + (1 - abs(nn[i])) * I.phys.ks
                n += 1
            snaps[sub]['stiffRe'] = [x / n for x in sumS] if n else [0, 0, 0]
            snaps[sub]['n'] = n
            snaps[sub]['Sg'] = getStress()
        O.step()
    return snaps

Gs = Y / (2 * (1 + nu)); Ystar = Y / (2 * (1 - nu ** 2)); Rstar = R / 2
kno_exp = 4. / 3. * Ystar * math.sqrt(Rstar)
kso_exp_new = 8 * math.sqrt(Rstar) * (1.0 / ((2 - nu) / Gs + (2 - nu) / Gs))
kso_exp_old = 2 * math.sqrt(4 * Rstar) * Gs / (2 - nu)
maxerr = dict(cell=0, vg=0, newton=0, kn=0, E=0, stiff=0, stress=0)
nint_hist = []
for it in range(400):
    sn = stepSub()
    # 1) prologue: hSize(after) = hSize + dt*velGrad*hSize, velGrad = value before
    s0 = sn[-1]; s1 = sn[0]
    H = s0['hSize'] + O.dt * s0['velGrad'] * s0['hSize']
    maxerr['cell'] = max(maxerr['cell'], max(abs((H - s1['hSize'])[i, j]) for i in range(3) for j in range(3)) / L)
    # 2) PeriTriax: sub-step index 3 (engines 0..4, +prologue at -1)
    b4 = sn[3]; a4 = sn[4]
    cellSize = [s1['hSize'][i, i] for i in range(3)]
    area = [cellSize[1] * cellSize[2], cellSize[0] * cellSize[2], cellSize[0] * cellSize[1]]
    doUpdate = (b4['iter'] % t.globUpdate == 0) or min(b4['stiff']) <= 0
    if doUpdate:
        st = a4['stiff']; stiffRe = a4['stiffRe']; n = a4['n']; Sg = a4['Sg']
        maxerr['stiff'] = max(maxerr['stiff'], max(abs(stiffRe[i] - st[i]) / max(1e-30, abs(st[i])) for i in range(3)) if n else 0)
        stressNow = [Sg[i, i] for i in range(3)]
        stiffNow = stiffRe
    else:
        stressNow = list(b4['stress']); stiffNow = list(b4['stiff'])
    # PeriTriax velGrad formula
    vg = []
    for ax in range(3):
        sr = 1 / O.dt * (t.goal[ax] - stressNow[ax]) * area[ax] / (stiffNow[ax] if stiffNow[ax] > 0 else 1.)
        sr = (1 - t.growDamping) * sr + .8 * b4['prevGrow'][ax]
        if abs(sr) > t.maxStrainRate[ax]: sr = math.copysign(t.maxStrainRate[ax], sr)
        vg.append(sr)
    maxerr['vg'] = max(maxerr['vg'], max(abs(vg[i] - a4['velGrad'][i, i]) for i in range(3)))
    # predicted stress after controller
    for ax in range(3):
        pred = stressNow[ax] + (vg[ax] * O.dt / cellSize[ax]) * (stiffNow[ax] / area[ax]) if stiffNow[ax] > 0 else stressNow[ax]
        maxerr['stress'] = max(maxerr['stress'], abs(pred - a4['stress'][ax]) / 1e6)
    # 3) Newton: sub-step 4 -> 5
    b5 = sn[4]; a5 = sn[5]
    Vg = b5['velGrad']; pVg = b5['prevVelGrad']; dVg = Vg - pVg
    for bi, b in enumerate(O.bodies):
        f = O.forces.f(b.id)
        x = b5['pos'][bi]; v = b5['vel'][bi]
        fl = v - pVg * x
        acc = f / b.state.mass
        for i in range(3):
            sgn = 0 if acc[i] * (fl[i] + 0.5 * O.dt * acc[i]) == 0 else math.copysign(1, acc[i] * (fl[i] + 0.5 * O.dt * acc[i]))
            acc[i] *= 1 - nw.damping * sgn
        acc += pVg * v
        vn = v + O.dt * acc
        vn += dVg * x
        xn = x + vn * O.dt
        e = max((vn - a5['vel'][bi]).norm() / max(1e-12, vn.norm()), (xn - a5['pos'][bi]).norm() / R)
        maxerr['newton'] = max(maxerr['newton'], e)
    # 4) Hertz
    Esum = 0; nreal = 0
    for I in O.interactions:
        if not I.isReal: continue
        nreal += 1
        d = I.geom.penetrationDepth
        maxerr['kn'] = max(maxerr['kn'], abs(I.phys.kn - 1.5 * I.phys.kno * math.sqrt(max(d, 0))) / max(1, I.phys.kn),
                           abs(I.phys.normalForce.norm() - I.phys.kno * max(d, 0) ** 1.5) / max(1e-9, I.phys.normalForce.norm()))
        Esum += 0.4 * I.phys.kno * max(d, 0) ** 2.5
    if nreal:
        maxerr['E'] = max(maxerr['E'], abs(Esum - hertz.normElastEnergy()) / max(1e-30, Esum))
    nint_hist.append(nreal)
print("NREAL first 12 iters:", nint_hist[:12], "min/max over 400:", min(nint_hist), max(nint_hist), "bodies", K)
I0 = [I for I in O.interactions if I.isReal][0]
print("KNO", I0.phys.kno, "expected 4/3*Y*/... =", kno_exp, "rel", I0.phys.kno / kno_exp - 1)
print("KSO", I0.phys.kso, "expected(new formula)", kso_exp_new, "expected(old formula)", kso_exp_old)
print("KN", I0.phys.kn, "KS", I0.phys.ks, "delta", I0.geom.penetrationDepth, "shearForce", I0.phys.shearForce, "tanphi", I0.phys.tangensOfFrictionAngle)
print("MAXERR", json.dumps(maxerr))
print("iter", O.iter, "stress", t.stress, "stiff", t.stiff, "velGrad diag", [O.cell.velGrad[i, i] for i in range(3)], "currUnbalanced", t.currUnbalanced)
# check doneHook/pause semantics: run normally until done
O.subStepping = False
O.run(200000, True)
print("DONE_HOOK_ITER", doneIter[:3], "O.iter after wait", O.iter, "subStep", O.subStep)
print("unbalancedForce(False)", unbalancedForce(False), "unbalancedForce(True)", unbalancedForce(True), "triax.currUnbalanced", t.currUnbalanced)
print("stress", t.stress, "getStress diag", [getStress()[i, i] for i in range(3)])
