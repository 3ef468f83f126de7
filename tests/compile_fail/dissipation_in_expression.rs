gr::constraint! {
    pub struct Kern;
    fields { phi, v^i }
    params { sigma }
    dt phi = advec(v) phi + dissipation(sigma);
}

fn main() {}
