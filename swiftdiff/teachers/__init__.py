"""The cached one-step teacher: stage 1's result, built once and shared by every study worker.

    HOME/teachers/<key>/    (the home folder: storage/ unless --home says otherwise)
        manifest.json     what went in (data fingerprint, teacher weights digest, stage-1 settings)
                          and Acc_t, the teacher's best-of-K ADE on the validation windows (eq. 12)
        one_step.pt       the one-step TransFusion checkpoint
        validation.pt     M fixed pairs (x^O_m, eps_m) with their inpainting noise and the
                          teacher's outputs F_t on them (eq. 10-11), and the validation windows

Time_t (eq. 13) is not cached: every trial times the teacher beside its student (scoring.py).

The key is a content hash of (the algorithm's version, data fingerprint, teacher weights, stage-1
and validation settings): the same inputs give the same folder, so a second build is a cache hit
that trains nothing, and a change of any input builds anew. The versions stand for the code: a
change that alters what a stage produces from the same inputs bumps its version, and every entry
made before, bundled or not, becomes a miss (tests/test_bundled_teachers.py recomputes the bundled
outputs with today's code, so a change that forgets the bump fails there). A folder appears only
when complete (it is built under a temporary name and renamed). Loading it needs neither the S-step
teacher nor stage 0.

The package ships the results of the tiny preset on the default synthetic dataset under
`swiftdiff/assets/teachers/` (the stage-0 checkpoint as `<stage-0 key>.pt`, the cached one-step
teacher as `<key>/`), made by `teacher build --preset tiny` itself: stages 0 and 1 take about 50
and 30 minutes on a 2-core CPU, the rest of the pipeline minutes. Only exactly those inputs hit them.

`keys.py` names an entry by its inputs, `entry.py` reads one (its typed manifest, the checkpoint
and the validation set) and finds one, `build.py` makes one (stages 0 and 1, under a lock).
"""
