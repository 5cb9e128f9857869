// expect: line 2: cannot import '/etc/passwd'
import "/etc/passwd" as secrets;
