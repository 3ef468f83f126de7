gr::constraint! {
    pub struct Kern;
    fields { phi, v_i }
    dt phi = advec(v) phi;
}

fn main() {}
