gr::constraint! {
    pub struct Kern;
    fields { phi, v^i }
    params { sigma }
    dissipation(sigma);
    Out = advec(v) phi;
}

fn main() {}
