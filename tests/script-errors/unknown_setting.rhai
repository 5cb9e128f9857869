// expect: line 2: sun has no setting 'power'
sun(#{dir: [0, 0, 1], power: 3});
