gr::constraint! {
    pub struct Kern;
    fields { phi, v^i }
    params { sigma }
    dissipation(sigma) except v;
    dt phi = advec(v) phi;
}

fn main() {}
