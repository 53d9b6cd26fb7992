from swiftdiff.device import cpu_features, cpu_model


def write_cpuinfo(tmp_path, flags):
    path = tmp_path / "cpuinfo"
    path.write_text(
        "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) Processor\n"
        f"flags\t\t: fpu vme sse sse2 {flags}\n\nprocessor\t: 1\n"
    )
    return path


def test_an_amx_host_is_named_with_every_matrix_feature(tmp_path):
    # the flags of a Sapphire Rapids guest, as /proc/cpuinfo spells them
    cpuinfo = write_cpuinfo(tmp_path, "avx2 avx512f avx512bw avx512_bf16 avx512_vnni amx_bf16 amx_int8 amx_tile")
    assert cpu_model(cpuinfo) == "Intel(R) Xeon(R) Processor"
    assert cpu_features(cpuinfo) == "AVX2, AVX-512, AVX-512 BF16, AMX"


def test_an_avx2_only_host_and_an_unreadable_one(tmp_path):
    assert cpu_features(write_cpuinfo(tmp_path, "avx avx2 fma bmi2")) == "AVX2"
    assert cpu_features(write_cpuinfo(tmp_path, "avx")) == "no AVX2"
    assert cpu_features(tmp_path / "missing") == "instruction sets unknown"
