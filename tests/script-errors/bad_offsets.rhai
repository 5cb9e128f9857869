// expect: line 2: act offsets[1] is [0, 0, 0]
rule_offsets([[1, 0, 0], [0, 0, 0]], [[1, 0, 0]]);
